"""The lab's day-one suite: probe each sensor, record 60 s, run the rig check, assert what it
finds and print the figures.

    .venv/bin/pytest -m hardware --rig rig.toml -s     # on the lab's rig (follow the prompts)
    .venv/bin/pytest -m hardware                       # on the simulated rig (--rig sim)

The same code runs on both: the commands' own functions (`daq probe`, `daq record`, `daq check
--yes`) on the rig that ``--rig`` names. On the simulated rig it shows that the suite works,
not that a real sensor does. On a real rig, run it with ``-s``: the check tells the operator
when to tap the plate and to start and stop the motor (the prompts are answered as --yes does,
so each action has its time window).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from daq.clock import Clock, SimulatedClock, SystemClock
from daq.rig import RigSpec, parse_rig_spec
from daq.stream import PLACEMENTS
from protocols.check.limits import limit

pytestmark = pytest.mark.hardware
RECORD_S = 60.0


@pytest.fixture(scope="module")
def rig(request: pytest.FixtureRequest) -> tuple[str, RigSpec]:
    text = str(request.config.getoption("--rig"))
    return text, parse_rig_spec(text)


def _clock(spec: RigSpec) -> Clock:
    return SimulatedClock(0) if spec.simulated else SystemClock()


@pytest.fixture(scope="module")
def certificate(rig: tuple[str, RigSpec], tmp_path_factory: pytest.TempPathFactory
                ) -> dict[str, Any]:
    """`daq check RIG --yes --out CERT.json`, through the command's own function."""
    import typer

    from daq.cli.check import _run

    out = tmp_path_factory.mktemp("hardware") / "rig-check.json"
    code = _run(rig[0], rig[1], out, yes=True, frequency=4.0, still_s=10.0, faults=[])
    cert: dict[str, Any] = json.loads(out.read_text())
    typer.echo(f"certificate: {out} (exit status {code})")
    return cert


@pytest.fixture(scope="module")
def recording(rig: tuple[str, RigSpec], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`daq record RIG --duration 60`, through the command's own function."""
    from daq.cli.session import _record

    out = tmp_path_factory.mktemp("hardware") / "record-60s.mcap"
    _record(rig[0], out, RECORD_S, rig[1].simulated)
    return out


def _urls(rig: tuple[str, RigSpec]) -> dict[str, str]:
    if rig[1].simulated:
        return {p: f"sim://{p}" for p in PLACEMENTS}
    return {s.placement: s.url for s in rig[1].sensors}


@pytest.mark.parametrize("placement", PLACEMENTS)
def test_probe_finds_a_wit_sensor(rig: tuple[str, RigSpec], placement: str) -> None:
    from daq.cli.wiring import open_port
    from daq.wit.device import probe

    clock = _clock(rig[1])
    transport = open_port(_urls(rig)[placement], clock)
    try:
        res = probe(transport, clock, seconds=2.0)
    finally:
        transport.close()
    print(f"\n{placement}: {res.url} baud {res.baud} framing {res.framing} "
          f"delivered {res.delivered_hz:.0f} Hz registers {res.registers}")
    assert not res.problems, res.problems
    assert res.framing in ("standard", "packet")
    assert res.registers.get("device id", "no answer") != "no answer"


@pytest.mark.slow  # 60 s of four simulated sensors: ~10 s here; CI runs it
def test_60_s_recording_is_complete(rig: tuple[str, RigSpec], recording: Path) -> None:
    from daq.session import open_session

    s = open_session(recording)
    assert not s.truncated
    assert not s.damaged
    rates = {}
    for p in PLACEMENTS:
        t = s.samples(p).t_ns
        assert len(t) > 0, f"{p}: no samples"
        rates[p] = (len(t) - 1) / ((t[-1] - t[0]) / 1e9)
        want = float(s.metadata["rig"][f"{p}.configured_hz"])
        print(f"\n{p}: {len(t)} samples in {RECORD_S:g} s, {rates[p]:.1f} Hz of {want:g}")
        assert abs(rates[p] - want) / want <= limit("rate_fail"), p
    assert not s.losses, [(x.topic, x.samples) for x in s.losses]


def _step(cert: dict[str, Any], name: str) -> dict[str, Any]:
    step: dict[str, Any] = next(s for s in cert["steps"] if s["name"] == name)
    print(f"\n{step['title']}: {step['verdict'].upper()}  {step['reason']}")
    for k, v in step["figures"].items():
        print(f"  {k}: {v}")
    for p, fig in step["sensors"].items():
        shown = {k: v for k, v in fig.items() if k not in ("url", "reason")}
        print(f"  {p}: {shown}")
    return step


@pytest.mark.parametrize("name", ["identity", "still", "sync", "drive"])
def test_rig_check_step_does_not_fail(certificate: dict[str, Any], name: str) -> None:
    step = _step(certificate, name)
    assert step["verdict"] != "fail", step["reason"]


def test_rig_check_certificate_names_every_sensor(certificate: dict[str, Any]) -> None:
    assert set(certificate["devices"]) == set(PLACEMENTS)
    assert all(certificate["devices"].values())
    assert certificate["verdict"] in ("pass", "warn")
