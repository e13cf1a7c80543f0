"""``daq run --live*`` on the real CLI: an unreachable viewer never stops a session."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from daq.cli import app
from daq.session import open_session
from tests.daq.test_live import closed_port, read_rrd

TINY = """
[protocol]
name = "tiny"
description = "two short trials"
frequencies_hz = [2.0, 3.0]
repeats = 1
hold_s = 4.0
rest_s = 1.0
settle_s = 1.0
amplitude_mm = 3.0
order = "sequential"
frequency_tolerance_hz = 0.1
lock_timeout_s = 15.0

[exposure]
action_vdv_m_s175 = 9.1
limit_vdv_m_s175 = 21.0

[postures.a0]
instruction = "Sit upright."
"""


@pytest.mark.slow
def test_run_with_unreachable_viewer_completes_its_session(tmp_path: Path) -> None:
    from analysis.trials import analyze_session

    proto = tmp_path / "tiny.toml"
    proto.write_text(TINY)
    url = f"rerun+http://127.0.0.1:{closed_port()}/proxy"
    session, live = tmp_path / "s.mcap", tmp_path / "live.rrd"
    result = CliRunner().invoke(app, [
        "run", str(proto), "--rig", "sim:3", "--subject", "S01", "--fast", "--out", str(session),
        "--live-connect", url, "--live-save", str(live),
    ])
    assert result.exit_code == 0, result.output
    assert "cannot be reached" in result.output
    assert [t.status for t in open_session(session).trials()] == ["completed", "completed"]
    # the live estimate of each hold agrees with the after-the-fact analysis of the file
    _, live_h = read_rrd(live, "/stht/trial/**").column("/stht/trial/forehead", "Scalars:scalars")
    offline = [r.stht["lockin/forehead"] for r in analyze_session(str(session)).trials]
    assert live_h == pytest.approx(offline, rel=0.03)


@pytest.mark.parametrize(("args", "words"), [
    (["--live-save", "x.mcap"], "must end in .rrd"),
    (["--live-connect", "localhost:9876"], "not a Rerun viewer address"),
])
def test_bad_live_options_exit_2(tmp_path: Path, args: list[str], words: str) -> None:
    result = CliRunner().invoke(app, ["run", "demo", "--rig", "sim", "--subject", "S01", "--fast",
                                      "--out", str(tmp_path / "s.mcap"), *args])
    assert result.exit_code == 2
    assert words in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "s.mcap").exists()
