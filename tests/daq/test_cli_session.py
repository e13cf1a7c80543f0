"""`daq info`, `daq recover`, `daq record` through the real typer app."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from daq.cli import app
from daq.session import open_session
from tests.daq.test_session import make_stream, trial_events, write

runner = CliRunner()


def _session(tmp_path: Path) -> Path:
    path = tmp_path / "s.mcap"
    evs = trial_events("a1-2.5-r1", 0) + trial_events("a1-3.0-r1", 5 * 10**9, outcome="skipped",
                                                       message="subject asked to stop")
    write(path, [*make_stream(10.0), *evs])
    return path


def test_info_json_lists_trials_sensors_and_subject(tmp_path: Path) -> None:
    res = runner.invoke(app, ["info", str(_session(tmp_path)), "--format", "json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)
    assert info["truncated"] is False
    assert info["subject"]["id"] == "P07"
    assert [(t["posture"], t["frequency_hz"], t["repeat"], t["status"], t["reason"])
            for t in info["trials"]] == [("a1", 2.5, 1, "completed", ""),
                                         ("a1", 2.5, 1, "skipped", "subject asked to stop")]
    assert info["trials"][1]["start_ns"] == 5 * 10**9
    assert info["trials"][1]["end_ns"] == 9 * 10**9
    seat = next(s for s in info["sensors"] if s["placement"] == "seat")
    assert abs(seat["delivered_hz"] - 1600.0) < 1.0
    assert seat["lost_samples"] == 0
    assert seat["checksum_errors"] == 2
    assert seat["samples"] == 16000


def test_info_on_a_cut_file_says_truncated(tmp_path: Path) -> None:
    data = _session(tmp_path).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    res = runner.invoke(app, ["info", str(cut)])
    assert res.exit_code == 0, res.output
    assert "TRUNCATED" in res.output
    info = json.loads(runner.invoke(app, ["info", str(cut), "--format", "json"]).output)
    assert info["truncated"] is True
    assert 0 < info["duration_s"] < 10


def test_bad_input_is_one_line_and_exit_2(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_text("not a session\n")
    for args in (["info", str(junk)], ["info", str(tmp_path / "missing.mcap")],
                 ["info", str(_session(tmp_path)), "--format", "xml"],
                 ["recover", str(junk), "--out", str(tmp_path / "x.mcap")],
                 ["record", "sim", "--out", str(tmp_path / "r.mcap"), "--duration", "-1"]):
        res = runner.invoke(app, args)
        assert res.exit_code == 2, (args, res.output)
        assert "Traceback" not in res.output
        assert len(res.output.strip().splitlines()) == 1, res.output


def test_recover_cli_makes_a_complete_file(tmp_path: Path) -> None:
    data = _session(tmp_path).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 4])
    fixed = tmp_path / "fixed.mcap"
    res = runner.invoke(app, ["recover", str(cut), "--out", str(fixed)])
    assert res.exit_code == 0, res.output
    assert "cut short" in res.output
    s = open_session(fixed)
    assert not s.truncated
    assert len(s.samples("seat")) == len(open_session(cut).samples("seat"))


def test_record_fast_sim_rig(tmp_path: Path) -> None:
    out = tmp_path / "rec.mcap"
    res = runner.invoke(app, ["record", "sim", "--out", str(out), "--duration", "3", "--fast"])
    assert res.exit_code == 0, res.output
    s = open_session(out)
    assert not s.truncated
    assert [e.kind for e in s.events] == ["session_start", "session_end"]
    assert set(s.placements) == {"forehead", "backhead", "seat", "plate"}
    for p in s.placements:
        assert abs(s.sensor_stats[p].delivered_hz - 1600.0) < 20
        assert s.sensor_stats[p].samples > 2.5 * 1600
    assert len(s.health) >= 8
