"""`analyze session` on the real CLI app: outputs, and bad input as exit 2 without traceback."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.writer import Writer
from typer.testing import CliRunner

from analysis.cli import app
from tests.analysis.synth import write_session

runner = CliRunner()


def _transfer(post: str, f: float) -> complex:
    return 1.5 if post == "a0" else 1.2


def test_session_command_writes_the_report(tmp_path: Path) -> None:
    path = write_session(tmp_path / "s.mcap", _transfer, freqs=(2.0, 3.0))
    out = tmp_path / "out"
    res = runner.invoke(app, ["session", str(path), "--out", str(out)])
    assert res.exit_code == 0, res.output
    for name in ("trials.csv", "curves.csv", "summary.json", "report.html"):
        assert (out / name).exists()
    assert "report.html" in res.output
    assert "a1" in res.output


def _other_mcap(path: Path) -> Path:
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros1", library="someone-else")
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/chatter", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()  # type: ignore[no-untyped-call]
    return path


@pytest.mark.parametrize("kind", ["text", "other_mcap", "missing", "empty"])
def test_bad_input_exit_2_clear_message(tmp_path: Path, kind: str) -> None:
    path = tmp_path / "bad.mcap"
    if kind == "text":
        path.write_text("hello, not a session\n")
    elif kind == "other_mcap":
        _other_mcap(path)
    elif kind == "empty":
        path.write_bytes(b"")
    res = runner.invoke(app, ["session", str(path), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    assert "error:" in res.output


def test_session_without_head_sensors_exit_2(tmp_path: Path) -> None:
    path = write_session(tmp_path / "s.mcap", _transfer, freqs=(2.0,), postures=("a0",),
                         placements=("seat", "plate"))
    res = runner.invoke(app, ["session", str(path), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "forehead" in res.output


def test_printed_summary_fits_80_columns(tmp_path: Path) -> None:
    path = write_session(tmp_path / "s.mcap", _transfer, freqs=(2.0, 3.0))
    res = runner.invoke(app, ["session", str(path), "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    # the report's path is as long as the temp dir; everything else fits 80 columns
    lines = [ln for ln in res.output.splitlines() if not ln.startswith("report: ")]
    assert max(len(line) for line in lines) <= 80
    assert "20.000" not in res.output  # reductions to one decimal
    assert "20.0" in res.output  # 1.2 vs 1.5: a 20 % reduction


def test_rerun_view_opens_through_open_viewer(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import analysis.rerun_export as rx

    opened: list[Path] = []
    monkeypatch.setattr(rx, "open_viewer", lambda p: opened.append(Path(p)))
    path = write_session(tmp_path / "s.mcap", _transfer, freqs=(2.0,), postures=("a0",))
    rrd = tmp_path / "s.rrd"
    res = runner.invoke(app, ["session", str(path), "--out", str(tmp_path / "o"),
                              "--rerun", str(rrd), "--rerun-view"])
    assert res.exit_code == 0, res.output
    assert opened == [rrd]
    assert rrd.stat().st_size > 0
