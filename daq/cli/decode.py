"""`daq decode`: decode a raw WIT capture into a table of frames."""

from __future__ import annotations

import contextlib
import itertools
import json
import sys
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, BinaryIO

import typer

from daq.cli_errors import check_new_file, fail, os_error_text, staged_file
from daq.wit.units import GYRO_FULL_SCALE_DPS_DEFAULT

if TYPE_CHECKING:  # numpy and pyarrow are loaded by the command, not by --help
    import pyarrow as pa

    from daq.wit.decoder import Decoder
    from daq.wit.frames import Frames

_CHUNK_BYTES = 1 << 20
_BATCH_ROWS = 1 << 20  # rows per table written: ~200 MB of columns at a time
_MCAP_MAGIC = b"\x89MCAP"


def decode_file(
    path: Path, gyro_full_scale_dps: float, *, keep_frames: bool = True
) -> tuple[list[Frames], Decoder]:
    """Decode a whole raw capture file, reading it in 1 MiB chunks: the frames of each read.

    ``keep_frames=False`` counts only (``--stats``): no frames are kept, and memory stays
    at one read whatever the file's size.
    """
    from daq.wit.decoder import Decoder

    dec = Decoder(gyro_full_scale_dps)
    parts = []
    with path.open("rb") as fh:
        while chunk := fh.read(_CHUNK_BYTES):
            frames = dec.feed_frames(chunk)
            if keep_frames:
                parts.append(frames)
    last = dec.feed_frames(b"", final=True)
    return ([*parts, last] if keep_frames else []), dec


def _tables(parts: list[Frames], types: list[int]) -> Iterator[pa.Table]:
    """The frame table in Arrow tables of about ``_BATCH_ROWS`` rows, one schema: each built
    in a second thread while the one before it is written (both release the GIL)."""

    def batches() -> Iterator[list[Frames]]:
        group: list[Frames] = []
        rows = 0
        for part in parts:
            group.append(part)
            rows += len(part)
            if rows >= _BATCH_ROWS:
                yield group
                group, rows = [], 0
        if rows or len(group) == len(parts):  # an empty capture: a table of its header
            yield group

    from daq.wit.frames import Frames

    groups = batches()

    def build() -> pa.Table | None:
        group = next(groups, None)
        return None if group is None else Frames.concat(group).to_arrow(types)

    with ThreadPoolExecutor(1) as pool:
        pending = pool.submit(build)
        while (table := pending.result()) is not None:
            pending = pool.submit(build)
            yield table


def write_table(parts: list[Frames], types: list[int], sink: Path | BinaryIO,
                csv: bool) -> None:
    """The frame table as CSV (type as text) or Parquet (type dictionary-encoded), via Arrow,
    a batch of rows at a time; ``types``: the frame types of the whole capture."""
    import pyarrow as pa
    import pyarrow.csv as pa_csv
    import pyarrow.parquet as pq

    tables = _tables(parts, types)
    first = next(tables)
    with contextlib.ExitStack() as stack:
        if csv:
            fh = stack.enter_context(sink.open("wb")) if isinstance(sink, Path) else sink
            # No value of this table needs quotes (Arrow would quote every header name and
            # every text value): the header is written here, the rows unquoted.
            fh.write((",".join(first.column_names) + "\n").encode())
            text = first.schema.set(1, pa.field("type", pa.string()))
            options = pa_csv.WriteOptions(include_header=False, quoting_style="none")
            writer = stack.enter_context(pa_csv.CSVWriter(fh, text, write_options=options))
            for table in itertools.chain((first,), tables):
                writer.write_table(table.cast(text))
        else:  # the values are not worth a dictionary: only the type is one
            writer = stack.enter_context(pq.ParquetWriter(sink, first.schema,
                                                          use_dictionary=["type"]))
            for table in itertools.chain((first,), tables):
                writer.write_table(table)


def decode(
    file: Annotated[Path, typer.Argument(
        help="Raw capture: the bytes a sensor sent, as recorded.")],
    out: Annotated[Path | None, typer.Option(
        "--out", "-o", help="Write the frame table to FILE.csv or FILE.parquet.")] = None,
    stats: Annotated[bool, typer.Option(
        "--stats", help="Print decoder counters as one JSON object.")] = False,
    gyro_fs: Annotated[float, typer.Option(
        "--gyro-fs", help="Gyro full scale, deg/s (2000 or 4000).")] = GYRO_FULL_SCALE_DPS_DEFAULT,
) -> None:
    """Decode a raw WIT capture: one row per valid frame, values in physical units.

    Without --out or --stats the table goes to standard output as CSV.
    """
    if out is not None and out.suffix.lower() not in (".csv", ".parquet"):
        raise fail(f"--out must end in .csv or .parquet, got {out.name!r}")
    if gyro_fs <= 0:
        raise fail(f"--gyro-fs must be positive, got {gyro_fs}")
    if not file.exists():
        raise fail(f"no such file: {file}")
    if not file.is_file():
        raise fail(f"not a regular file: {file}")
    if out is not None:
        check_new_file(out, "--out", force=True)  # a table may be replaced, not a folder
    try:
        with file.open("rb") as fh:
            head = fh.read(len(_MCAP_MAGIC))
        if head == _MCAP_MAGIC:
            raise fail(
                f"{file} is an MCAP session file, not a raw capture; "
                "replay its raw channel with replay:// instead"
            )
        parts, dec = decode_file(file, gyro_fs, keep_frames=out is not None or not stats)
    except OSError as exc:
        raise fail(f"cannot read {file}: {exc.strerror or exc}") from exc

    if dec.stats.frames == 0 and dec.stats.bytes_seen > 0:
        typer.echo(
            f"warning: no valid WIT frame in {dec.stats.bytes_seen} bytes "
            "(wrong file, or a capture at the wrong baud rate?)",
            err=True,
        )
    types = sorted(dec.stats.frames_by_type)
    if out is not None:
        try:  # under a temporary name, moved into place when complete
            with staged_file(out) as tmp:
                write_table(parts, types, tmp, csv=out.suffix.lower() == ".csv")
        except OSError as exc:
            raise fail(f"cannot write {out}: {os_error_text(exc)}; nothing was written",
                       code=1) from exc
    if stats:
        typer.echo(json.dumps(dec.stats.as_dict()))
    elif out is None:
        sys.stdout.flush()
        write_table(parts, types, sys.stdout.buffer, csv=True)
        sys.stdout.buffer.flush()


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""
    app.command("decode")(decode)
