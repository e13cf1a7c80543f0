"""`daq decode`: decode a raw WIT capture into a table of frames."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from daq.cli_errors import check_new_file, fail, os_error_text, staged_file
from daq.wit.decoder import Decoder
from daq.wit.frames import Frames
from daq.wit.units import GYRO_FULL_SCALE_DPS_DEFAULT

_CHUNK_BYTES = 1 << 20
_MCAP_MAGIC = b"\x89MCAP"


def decode_file(path: Path, gyro_full_scale_dps: float) -> tuple[Frames, Decoder]:
    """Decode a whole raw capture file, reading it in 1 MiB chunks."""
    dec = Decoder(gyro_full_scale_dps)
    parts = []
    with path.open("rb") as fh:
        while chunk := fh.read(_CHUNK_BYTES):
            parts.append(dec.feed(chunk).frames)
    parts.append(dec.flush().frames)
    return Frames.concat(parts), dec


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
        frames, dec = decode_file(file, gyro_fs)
    except OSError as exc:
        raise fail(f"cannot read {file}: {exc.strerror or exc}") from exc

    if len(frames) == 0 and dec.stats.bytes_seen > 0:
        typer.echo(
            f"warning: no valid WIT frame in {dec.stats.bytes_seen} bytes "
            "(wrong file, or a capture at the wrong baud rate?)",
            err=True,
        )
    table = frames.to_pandas()
    if out is not None:
        try:  # under a temporary name, moved into place when complete
            with staged_file(out) as tmp:
                if out.suffix.lower() == ".csv":
                    table.to_csv(tmp, index=False)
                else:
                    table.to_parquet(tmp, index=False)
        except OSError as exc:
            raise fail(f"cannot write {out}: {os_error_text(exc)}; nothing was written",
                       code=1) from exc
    if stats:
        typer.echo(json.dumps(dec.stats.as_dict()))
    elif out is None:
        typer.echo(table.to_csv(index=False), nl=False)


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""
    app.command("decode")(decode)
