"""`daq decode` on the real CLI app, and the committed sample capture."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from daq.cli import app
from tests.daq.wit_capture import PATH, make_capture

runner = CliRunner()


def _frame(type_code: int, words: bytes) -> bytes:
    body = bytes((0x55, type_code)) + words
    return body + bytes((sum(body) & 0xFF,))


@pytest.fixture
def capture(tmp_path: Path) -> Path:
    # 0x51: ax = 2048 -> 1 g, temp 2500 -> 25 degC; then a garbage byte; then 0x52 wx = 16384
    data = _frame(0x51, bytes.fromhex("0008 0000 0000 c409".replace(" ", "")))
    data += b"\x07" + _frame(0x52, bytes.fromhex("0040000000000000"))
    p = tmp_path / "cap.wit"
    p.write_bytes(data)
    return p


def test_stats_json(capture: Path) -> None:
    res = runner.invoke(app, ["decode", str(capture), "--stats"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == {
        "bytes": 23, "frames": 2, "by_type": {"0x51": 1, "0x52": 1},
        "skipped_bytes": 1, "checksum_errors": 0,
    }


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_out_table(capture: Path, tmp_path: Path, suffix: str) -> None:
    out = tmp_path / f"t{suffix}"
    res = runner.invoke(app, ["decode", str(capture), "--out", str(out)])
    assert res.exit_code == 0, res.output
    t = pd.read_csv(out) if suffix == ".csv" else pd.read_parquet(out)
    assert list(t.columns[:6]) == ["offset", "type", "ax", "ay", "az", "temp_c"]
    assert t["offset"].tolist() == [0, 12]
    assert t["type"].tolist() == ["0x51", "0x52"]
    assert t.loc[0, "ax"] == 1.0
    assert t.loc[0, "temp_c"] == 25.0
    assert bool(t["wx"].isna().iloc[0])
    assert t.loc[1, "wx"] == 1000.0


def test_csv_to_stdout(capture: Path) -> None:
    res = runner.invoke(app, ["decode", str(capture)])
    assert res.exit_code == 0
    assert res.stdout.splitlines()[0].startswith("offset,type,ax,ay,az,temp_c")
    assert len(res.stdout.splitlines()) == 3


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["decode", "/nonexistent/x.wit"], "no such file"),
        (["decode", "/tmp"], "not a regular file"),
        (["decode", "CAP", "--out", "x.xlsx"], "--out must end in .csv or .parquet"),
    ],
)
def test_bad_input_exit_2(capture: Path, args: list[str], message: str) -> None:
    args = [str(capture) if a == "CAP" else a for a in args]
    res = runner.invoke(app, args)
    assert res.exit_code == 2
    assert message in res.stderr
    assert "Traceback" not in res.output


def test_session_file_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "s.mcap"
    p.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    res = runner.invoke(app, ["decode", str(p)])
    assert res.exit_code == 2
    assert "MCAP session file" in res.stderr


def test_sample_capture_is_current_and_loses_no_intact_frame(tmp_path: Path) -> None:
    cap = make_capture()
    assert PATH.read_bytes() == cap.data, "regenerate: python -m tests.daq.wit_capture"
    out = tmp_path / "seat.csv"
    res = runner.invoke(app, ["decode", str(PATH), "--stats", "--out", str(out)])
    assert res.exit_code == 0
    stats = json.loads(res.stdout)
    assert stats["frames"] == len(cap.intact)
    assert stats["checksum_errors"] >= cap.corrupted
    t = pd.read_csv(out)
    assert t["offset"].tolist() == [off for off, _ in cap.intact]
    assert t["type"].tolist() == [f"0x{f[1]:02X}" for _, f in cap.intact]
    # seat tilted 8 degrees: mean az = cos(8 deg) = 0.990 g
    assert t.loc[t["type"] == "0x51", "az"].mean() == pytest.approx(0.990, abs=0.01)


def _mixed_capture(path: Path, late_type: int | None) -> None:
    """About 1.9 MB (two reads of ``daq decode``) of acc, gyro, angle, magnetometer and
    0x61 packets (two types that share columns with others), random words; ``late_type``
    frames only after the first read."""
    from daq.wit.frames import encode_packet61, encode_standard

    rng = np.random.default_rng(7)
    words = rng.integers(-32768, 32767, (40_000, 9))
    parts = [np.frombuffer(encode_standard(t, words[:, :4]), np.uint8).reshape(-1, 11)
             for t in (0x51, 0x52, 0x53, 0x54)]
    ticks = np.concatenate(parts, axis=1).tobytes()  # 44 bytes a tick
    data = ticks[: 44 * 20_000] + encode_packet61(words[:5000]) + ticks[44 * 20_000 :]
    if late_type is not None:
        data += encode_standard(late_type, words[:3000, :4])
    path.write_bytes(data)


@pytest.mark.parametrize("late_type", [None, 0x56])
@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_streamed_table_equals_the_table_of_the_whole_capture(
    tmp_path: Path, late_type: int | None, suffix: str
) -> None:
    """The table is written while the capture is read, its columns chosen from the first
    read; a type seen only later (0x56, pressure) makes it start again with every column.
    Either way it holds what the frames of the whole capture hold (the in-memory table,
    built another way), and an independent reader (DuckDB) reads the same numbers."""
    import duckdb

    from daq.cli.decode import decode_file
    from daq.wit.frames import Frames

    cap = tmp_path / "mixed.wit"
    _mixed_capture(cap, late_type)
    out = tmp_path / f"t{suffix}"
    res = runner.invoke(app, ["decode", str(cap), "--out", str(out)])
    assert res.exit_code == 0, res.output
    parts, _dec = decode_file(cap, 2000.0)
    want = Frames.concat(parts).to_pandas()
    kinds = set(want["type"])
    assert {"0x51", "0x52", "0x53", "0x54", "0x61"} <= kinds
    assert ("0x56" in kinds) == (late_type is not None)
    got = pd.read_csv(out) if suffix == ".csv" else pd.read_parquet(out)
    got["type"] = got["type"].astype(str)
    pd.testing.assert_frame_equal(got, want, check_dtype=False, rtol=1e-12 if suffix == ".csv"
                                  else 0, atol=0)
    if suffix == ".parquet":
        [(n, ax, temp)] = duckdb.sql(
            f"select count(*), sum(ax), sum(temp_c) from '{out}'").fetchall()
        assert n == len(want)
        assert ax == pytest.approx(want["ax"].sum(), rel=1e-12)
        assert temp == pytest.approx(want["temp_c"].sum(), rel=1e-12)
