"""`daq decode`: decode a raw WIT capture into a table of frames."""

from __future__ import annotations

import contextlib
import itertools
import json
import sys
from collections.abc import Generator, Iterable, Iterator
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


class _ReadError(Exception):
    """A read of the capture failed (an OSError of the input, not of the output)."""

    def __init__(self, exc: OSError) -> None:
        super().__init__(str(exc))
        self.exc = exc


class _NewTypeError(Exception):
    """A frame type the table's columns were not chosen for turned up after the first read."""


def _reads(path: Path, dec: Decoder) -> Generator[Frames, None, None]:
    """The frames of each 1 MiB read of ``path``, then the decoder's last ones."""
    try:
        with path.open("rb") as fh:
            while chunk := fh.read(_CHUNK_BYTES):
                yield dec.feed_frames(chunk)
    except OSError as exc:
        raise _ReadError(exc) from exc
    yield dec.feed_frames(b"", final=True)


def decode_file(
    path: Path, gyro_full_scale_dps: float, *, keep_frames: bool = True
) -> tuple[list[Frames], Decoder]:
    """Decode a whole raw capture file, reading it in 1 MiB chunks: the frames of each read.

    ``keep_frames=False`` counts only (``--stats``): no frames are kept, and memory stays
    at one read whatever the file's size.
    """
    from daq.wit.decoder import Decoder

    dec = Decoder(gyro_full_scale_dps)
    parts: list[Frames] | None = [] if keep_frames else None
    for frames in _reads(path, dec):
        if parts is not None:
            parts.append(frames)
    return parts or [], dec


def decode_to_file(path: Path, gyro_full_scale_dps: float, sink: Path, csv: bool) -> Decoder:
    """Decode ``path`` into the table file ``sink`` while it is read: the table's columns are
    those of the frame types of the first read; should a read bring another type, the table
    is written again from the start with the types of the whole capture (a second pass)."""
    from daq.wit.decoder import Decoder

    dec = Decoder(gyro_full_scale_dps)
    reads = _reads(path, dec)
    first = next(reads)
    types = first.types_present()

    def same_types() -> Iterator[Frames]:
        yield first
        for part in reads:
            if not set(part.types_present()) <= set(types):
                raise _NewTypeError
            yield part

    try:
        write_table(same_types(), types, sink, csv)
        return dec
    except _NewTypeError:
        reads.close()
    parts, dec = decode_file(path, gyro_full_scale_dps)
    write_table(parts, sorted(dec.stats.frames_by_type), sink, csv)
    return dec


def _tables(parts: Iterable[Frames], types: list[int]) -> Iterator[pa.Table]:
    """The frame table in Arrow tables of about ``_BATCH_ROWS`` rows, one schema: each built
    (and, when ``parts`` decodes as it goes, decoded) in a second thread while the one
    before it is written (both release the GIL)."""

    def batches() -> Iterator[list[Frames]]:
        group: list[Frames] = []
        rows = 0
        empty = True
        for part in parts:
            group.append(part)
            rows += len(part)
            if rows >= _BATCH_ROWS:
                yield group
                group, rows, empty = [], 0, False
        if rows or empty:  # an empty capture: a table of its header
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


def write_table(parts: Iterable[Frames], types: list[int], sink: Path | BinaryIO,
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
        else:
            # Only the type is worth a dictionary. The offsets (a step of 11 or 20 bytes) are
            # delta-encoded, and each float column is byte-stream-split (its bytes grouped by
            # significance before compression: a sensor's values share their high bytes):
            # the file is smaller and written faster than plain columns (15 M frames of random
            # words: 242 MB against 365 MB). Min/max statistics are kept for the columns a
            # reader selects rows by (offset, type), not for every value column (an eighth
            # of the writer's time).
            encoding = {f.name: "BYTE_STREAM_SPLIT" for f in first.schema
                        if pa.types.is_floating(f.type)}
            encoding["offset"] = "DELTA_BINARY_PACKED"
            writer = stack.enter_context(pq.ParquetWriter(
                sink, first.schema, use_dictionary=["type"], column_encoding=encoding,
                write_statistics=["offset", "type"],
                sorting_columns=[pq.SortingColumn(0)]))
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
    except OSError as exc:
        raise fail(f"cannot read {file}: {exc.strerror or exc}") from exc
    if head == _MCAP_MAGIC:
        raise fail(
            f"{file} is an MCAP session file, not a raw capture; "
            "replay its raw channel with replay:// instead"
        )
    try:
        if out is not None:
            try:  # under a temporary name, moved into place when complete
                with staged_file(out) as tmp:
                    dec = decode_to_file(file, gyro_fs, tmp, csv=out.suffix.lower() == ".csv")
            except OSError as exc:
                raise fail(f"cannot write {out}: {os_error_text(exc)}; nothing was written",
                           code=1) from exc
        else:  # to standard output: nothing can be written again, so decoded first
            parts, dec = decode_file(file, gyro_fs, keep_frames=not stats)
    except _ReadError as failed:
        raise fail(f"cannot read {file}: {failed.exc.strerror or failed.exc}") from failed.exc

    if dec.stats.frames == 0 and dec.stats.bytes_seen > 0:
        typer.echo(
            f"warning: no valid WIT frame in {dec.stats.bytes_seen} bytes "
            "(wrong file, or a capture at the wrong baud rate?)",
            err=True,
        )
    if stats:
        typer.echo(json.dumps(dec.stats.as_dict()))
    elif out is None:
        sys.stdout.flush()
        write_table(parts, sorted(dec.stats.frames_by_type), sys.stdout.buffer, csv=True)
        sys.stdout.buffer.flush()


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""
    app.command("decode")(decode)
