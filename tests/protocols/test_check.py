"""`daq check`: the rig check on the simulated rig, nominal and with each fault the simulator
injects; its certificate; `daq run --rig-check`; the limits table in the docs."""

from __future__ import annotations

import json
import re
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from daq.cli import app
from daq.cli.check import open_check
from daq.clock import SimulatedClock
from daq.rig import parse_rig_spec
from daq.session import open_session
from protocols.check import certificate
from protocols.check.limits import LIMITS, sync_budget_ms, table_markdown
from protocols.check.procedure import CheckOptions, RigCheck, Step

ROOT = Path(__file__).resolve().parents[2]
runner = CliRunner()


class Quiet:
    """The --yes prompter, silent; remembers what it was asked."""

    def __init__(self) -> None:
        self.asked: list[str] = []

    def say(self, text: str) -> None:
        pass

    def ask(self, text: str) -> bool:
        self.asked.append(text)
        return True


def check(*faults: tuple[str, str, dict[str, Any]]) -> tuple[dict[str, Step], str]:
    """The check on the simulated rig, shortened (the CLI's steps are 10-30 s): the same rig,
    faults and procedure as `daq check sim --yes`."""
    clock = SimulatedClock(0)
    opts = CheckOptions(still_s=3.0, tap_s=12.0, drive_s=3.0, identity_s=1.0)
    rig, exciter, tap = open_check("sim", parse_rig_spec("sim"), clock, opts, list(faults))
    with rig:
        procedure = RigCheck(rig, clock, exciter, Quiet(), opts, tap=tap, tick_s=0.1)
        steps = procedure.run()
    return {s.name: s for s in steps}, procedure.verdict()


@pytest.fixture(scope="module")
def nominal_cert(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("check") / "cert.json"
    res = runner.invoke(app, ["check", "sim", "--out", str(out), "--yes"])
    assert res.exit_code == 0, res.output
    assert "rig check: PASS" in res.output
    return out


def test_nominal_simulated_rig_passes_every_step(nominal_cert: Path) -> None:
    cert = json.loads(nominal_cert.read_text())
    assert cert["verdict"] == "pass"
    assert [s["name"] for s in cert["steps"]] == ["identity", "still", "sync", "drive"]
    for s in cert["steps"]:
        assert s["verdict"] == "pass", s
        assert s["reason"]
        assert set(s["sensors"]) == {"forehead", "backhead", "seat", "plate"}
    assert cert["simulated"] is True
    assert "shows nothing about a real WT9011G4K" in cert["notes"]["simulated"]
    still = cert["steps"][1]["sensors"]["seat"]
    assert abs(still["gravity_g"] - 1) < 0.01
    assert 100 < max(still["noise_density_ug_rthz"]) < 200  # the simulator's 150 µg/√Hz
    sync = cert["steps"][2]
    assert sync["figures"]["taps_found"] == 5
    assert sync["figures"]["worst_spread_ms"] < sync_budget_ms() / 4
    drive = cert["steps"][3]
    assert drive["figures"]["runner_would_lock"] is True
    assert abs(drive["sensors"]["seat"]["gain_vs_plate"] - 1) < 0.01


def test_certificate_page_is_one_self_contained_html(nominal_cert: Path) -> None:
    page = nominal_cert.with_suffix(".html").read_text()
    assert page.startswith("<!doctype html>")
    assert page.count("<section>") == 4
    assert page.count("data:image/png;base64,") == 3  # still, sync, drive
    assert "Simulated rig." in page
    assert "http" not in page  # nothing fetched


def test_one_failed_step_fails_the_command_with_its_reason(tmp_path: Path) -> None:
    out = tmp_path / "c.json"
    res = runner.invoke(app, ["check", "sim", "--out", str(out), "--yes",
                              "--fault", "forehead:upside_down"])
    assert res.exit_code == 1, res.output
    assert "rig check: FAIL" in res.output
    cert = json.loads(out.read_text())
    still = next(s for s in cert["steps"] if s["name"] == "still")
    assert still["verdict"] == "fail"
    assert still["reason"].startswith("forehead: upside down")


@pytest.mark.parametrize(("fault", "step", "words"), [
    (("seat", "wrong_baud", {}), "identity", "seat: bytes arrive"),
    (("plate", "silent", {}), "identity", "plate: silent"),
    (("forehead", "disconnect", {}), "identity", "forehead: disconnected"),
    (("backhead", "upside_down", {}), "still", "backhead: upside down"),
    (("plate", "noisy", {"factor": 10.0}), "still", "plate: noise"),
    (("forehead", "drift", {"ms_per_min": 3.0}), "sync", "forehead: its clock drifts"),
    (("seat", "seat_decoupled", {}), "drive", "seat: moves 70 % of the plate"),
    (("plate", "loose", {}), "drive", "plate: harmonic distortion"),
])
def test_each_fault_fails_its_step_with_its_reason(fault: tuple[str, str, dict[str, Any]],
                                                   step: str, words: str) -> None:
    steps, verdict = check(fault)
    assert verdict == "fail"
    assert steps[step].verdict == "fail", steps[step].reason
    assert steps[step].reason.startswith(words), steps[step].reason
    before = list(steps)[:list(steps).index(step)]
    assert all(steps[s].verdict == "pass" for s in before), [steps[s].reason for s in before]
    if fault[1] not in ("wrong_baud", "silent", "disconnect"):  # no samples: every step fails
        after = list(steps)[list(steps).index(step) + 1:]
        assert all(steps[s].verdict == "pass" for s in after), [steps[s].reason for s in after]


def test_a_rig_without_taps_fails_the_sync_step() -> None:
    clock = SimulatedClock(0)
    opts = CheckOptions(still_s=3.0, tap_s=4.0, drive_s=3.0, identity_s=1.0)
    rig, exciter, _ = open_check("sim", parse_rig_spec("sim"), clock, opts, [])
    with rig:
        steps = RigCheck(rig, clock, exciter, Quiet(), opts, tap=None).run()
    sync = steps[2]
    assert sync.verdict == "fail"
    assert sync.reason.startswith("0 taps found on the plate")


def test_bad_options_are_one_line_errors(tmp_path: Path) -> None:
    for args, words in ((["--fault", "knee:silent"], "expected PLACEMENT:KIND"),
                        (["--fault", "seat:melt"], "unknown fault 'melt'"),
                        (["--still-s", "5"], "--still-s: 5 s is outside 10-30 s")):
        res = runner.invoke(app, ["check", "sim", "--yes", "--out", str(tmp_path / "c.json"),
                                  *args])
        assert res.exit_code == 2, res.output
        assert words in res.output
        assert "Traceback" not in res.output
    rig = tmp_path / "rig.toml"
    rig.write_text("".join(f"[sensors.{p}]\nurl = 'serial:///dev/null{i}'\n"
                           for i, p in enumerate(("forehead", "backhead", "seat", "plate"))))
    res = runner.invoke(app, ["check", str(rig), "--yes", "--fault", "seat:silent"])
    assert res.exit_code == 2
    assert "simulated rig only" in res.output


def test_assess_warns_when_missing_failed_old_or_other_sensors(nominal_cert: Path) -> None:
    cert = json.loads(nominal_cert.read_text())
    ids = cert["devices"]
    assert certificate.assess(cert, ids) == []
    assert "no rig check given" in certificate.assess(None, ids)[0]
    failed = {**cert, "verdict": "fail",
              "steps": [{**cert["steps"][0], "verdict": "fail", "reason": "seat: silent"}]}
    assert certificate.assess(failed, ids) == ["the rig check FAILED (identity: seat: silent)"]
    later = datetime.fromisoformat(cert["made_at"]) + timedelta(hours=30)
    assert "30 h old" in certificate.assess(cert, ids, now=later)[0]
    swapped = {**ids, "seat": ids["plate"], "plate": ids["seat"]}
    (w,) = certificate.assess(cert, swapped)
    assert w.startswith("the rig check was made with other sensors: seat")


def test_run_stores_the_certificate_and_warns_without_one(nominal_cert: Path,
                                                          tmp_path: Path) -> None:
    from tests.protocols.test_run_sim import SHORT

    proto = tmp_path / "short.toml"
    proto.write_text(SHORT)
    base = ["run", str(proto), "--rig", "sim", "--subject", "S01", "--fast", "--rate", "400"]
    out = tmp_path / "with.mcap"
    res = runner.invoke(app, [*base, "--out", str(out), "--rig-check", str(nominal_cert)])
    assert res.exit_code == 0, res.output
    assert "warning: rig check" not in res.output
    md = open_session(out).metadata["rig_check"]
    assert md["status"] == "given"
    assert md["verdict"] == "pass"
    assert md["step.sync"].startswith("pass: every sensor saw the 5 taps")
    assert json.loads(md["certificate_json"])["devices"] == json.loads(
        nominal_cert.read_text())["devices"]

    out2 = tmp_path / "without.mcap"
    res = runner.invoke(app, [*base, "--out", str(out2)])
    assert res.exit_code == 0, res.output
    assert "warning: rig check" not in res.output  # a simulated rig: recorded, not warned
    md = open_session(out2).metadata["rig_check"]
    assert md["status"] == "missing"
    assert md["warnings"].startswith("no rig check given")

    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    res = runner.invoke(app, [*base, "--out", str(tmp_path / "x.mcap"), "--rig-check", str(bad)])
    assert res.exit_code == 2
    assert "--rig-check" in res.output
    assert "not a rig certificate" in res.output


def test_limits_table_in_the_docs_is_the_code_s() -> None:
    doc = (ROOT / "docs" / "rig-check.md").read_text()
    assert table_markdown() in doc
    rows = re.findall(r"^\| (\w+) \| ([\d.]+) \|", doc, flags=re.M)
    assert {k: float(v) for k, v in rows} == {k: v.value for k, v in LIMITS.items()}


def test_the_budget_is_one_degree_at_5_hz() -> None:
    assert sync_budget_ms() == pytest.approx(1 / 360 / 5 * 1e3)
    assert datetime.now(UTC)  # the certificate's times are UTC


def test_prompts_wait_for_the_operator_and_n_stops_with_a_certificate(tmp_path: Path) -> None:
    out = tmp_path / "c.json"
    res = runner.invoke(app, ["check", "sim", "--out", str(out)], input="y\nn\n")
    assert res.exit_code == 1, res.output
    assert "(y to start the identity step)" in res.output
    assert "(y to record the still step)" in res.output
    cert = json.loads(out.read_text())
    assert cert["verdict"] == "fail"
    assert cert["stopped"] == "stopped by the operator"
    assert [s["name"] for s in cert["steps"]] == ["identity"]
    assert "Stopped: stopped by the operator" in out.with_suffix(".html").read_text()


def test_a_real_rig_without_a_certificate_is_warned_about(capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    from daq.cli.run import rig_check_record

    md = rig_check_record(None, None, {"seat.device_id": "AB" * 12}, simulated=False)
    assert md["status"] == "missing"
    assert "warning: rig check: no rig check given (--rig-check CERT.json)" in \
        capsys.readouterr().err


@pytest.mark.slow  # a recorded session and its whole report: ~10 s
def test_the_session_report_shows_the_rig_check(nominal_cert: Path, tmp_path: Path) -> None:
    from analysis.cli import app as analyze
    from tests.protocols.test_run_sim import SHORT

    proto = tmp_path / "short.toml"
    proto.write_text(SHORT)
    session = tmp_path / "s.mcap"
    res = runner.invoke(app, ["run", str(proto), "--rig", "sim", "--subject", "S01", "--fast",
                              "--out", str(session), "--rig-check", str(nominal_cert)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(analyze, ["session", str(session), "--out", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    page = (tmp_path / "out" / "report.html").read_text()
    assert re.search(r"<th>Rig check</th><td>PASS on the simulated rig, made [^<]+ \(identity "
                     r"pass; still pass; sync pass; drive pass\)</td>", page)


def test_a_motor_at_another_speed_fails_the_drive_step() -> None:
    class Off:
        """The simulated motor, set half a hertz fast."""

        manual = False

        def __init__(self, inner: Any) -> None:
            self.inner = inner

        def set_frequency(self, hz: float) -> None:
            self.inner.set_frequency(hz + 0.5)

        def start(self) -> None:
            self.inner.start()

        def stop(self) -> None:
            self.inner.stop()

    clock = SimulatedClock(0)
    opts = CheckOptions(still_s=3.0, tap_s=12.0, drive_s=3.0, identity_s=1.0)
    rig, exciter, tap = open_check("sim", parse_rig_spec("sim"), clock, opts, [])
    with rig:
        steps = RigCheck(rig, clock, Off(exciter), Quiet(), opts, tap=tap).run()
    drive = steps[3]
    assert drive.verdict == "fail"
    assert drive.reason.startswith("plate: runs at 4.50 Hz, not the 4 Hz commanded")
    assert drive.figures["runner_would_lock"] is False


def test_a_plate_that_does_not_move_fails_the_drive_step() -> None:
    class Dead:
        """A motor that never turns."""

        manual = False

        def set_frequency(self, hz: float) -> None:
            pass

        def start(self) -> None:
            pass

        def stop(self) -> None:
            pass

    clock = SimulatedClock(0)
    opts = CheckOptions(still_s=3.0, tap_s=12.0, drive_s=3.0, identity_s=1.0)
    rig, _, tap = open_check("sim", parse_rig_spec("sim"), clock, opts, [])
    with rig:
        steps = RigCheck(rig, clock, Dead(), Quiet(), opts, tap=tap).run()
    assert steps[3].verdict == "fail"
    assert steps[3].reason.startswith("plate: does not move")


def test_the_figures_are_what_the_simulator_injected() -> None:
    steps, _ = check(("backhead", "drift", {"ms_per_min": 3.0}),
                     ("seat", "seat_decoupled", {"gain": 0.8, "lag_deg": 10.0}),
                     ("plate", "noisy", {"factor": 10.0}))
    assert steps["sync"].sensors["backhead"]["drift_ms_per_min"] == pytest.approx(3.0, rel=0.1)
    seat = steps["drive"].sensors["seat"]
    assert seat["gain_vs_plate"] == pytest.approx(0.8, abs=0.01)
    assert seat["phase_vs_plate_deg"] == pytest.approx(-10.0, abs=0.5)
    # the simulator's part: 150 µg/√Hz; ten times it
    nd = steps["still"].sensors["plate"]["noise_density_ug_rthz"]
    assert sum(nd) / 3 == pytest.approx(1500, rel=0.15)
