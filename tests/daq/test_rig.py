"""Rig files, the simulated rig, and what a Sensor delivers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from daq.cli.wiring import make_rig
from daq.clock import SimulatedClock
from daq.rig import RigError, load_rig, parse_rig_file, parse_rig_spec
from daq.sim import Simulator, SimWorld
from daq.stream import PLACEMENTS, RawChunk, SampleBatch, StreamItem

GOOD = "\n".join(
    f'[sensors.{p}]\nurl = "sim://{p}"\n' for p in PLACEMENTS
)


def write(tmp_path: Path, text: str) -> str:
    f = tmp_path / "rig.toml"
    f.write_text(text)
    return str(f)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("sensors = 3", "sensors: missing"),
        ("[sensors", "not valid TOML"),
        (GOOD + "[sensors.knee]\nurl='sim://seat'\n", "sensors.knee: unknown placement"),
        (GOOD.replace("sim://plate", "tcp://x"), "sensors.plate.url: unknown scheme"),
        (GOOD.replace('url = "sim://seat"', 'url = "sim://forehead"'), "sensors.seat.url: .* also"),
        (GOOD.replace("[sensors.plate]\nurl = \"sim://plate\"\n", ""), "sensors.plate: missing"),
        (GOOD + "rate_hz = -5\n", r"rate_hz: must be a positive"),
        ("rate_hz = 'fast'\n" + GOOD, r"rate_hz: must be a positive"),
        (GOOD.replace('url = "sim://seat"', 'url = "sim://seat"\ndevice_id = "xyz"'),
         "sensors.seat.device_id: must be 24 hex"),
        ("colour = 1\n" + GOOD, "colour: unknown key"),
    ],
)
def test_rig_file_errors_name_the_key(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(RigError, match=match):
        parse_rig_file(write(tmp_path, text))


def test_missing_file_and_bad_spec(tmp_path: Path) -> None:
    with pytest.raises(RigError, match="no such rig file"):
        load_rig(str(tmp_path / "nope.toml"), SimulatedClock())
    with pytest.raises(RigError, match="sim:SEED"):
        load_rig("sim:abc", SimulatedClock())


@pytest.mark.parametrize("spec", ["sim:-3", "sim:+3", "sim:3.5", "sim:", "sim: 3", "sim:٣"])
def test_one_rule_for_sim_seed(spec: str) -> None:
    """A subject seed is a whole number >= 0 (the generator refuses negative seeds), for the
    rig and the CLI's wiring alike: both read the spec through ``parse_rig_spec``."""
    with pytest.raises(RigError, match="integer SEED >= 0"):
        parse_rig_spec(spec)
    with pytest.raises(RigError, match="integer SEED >= 0"):
        make_rig(spec, SimulatedClock())
    assert parse_rig_spec("sim:0").subject_seed == 0
    assert parse_rig_spec("sim:12").subject_seed == 12
    assert parse_rig_spec("sim").simulated
    assert parse_rig_spec("sim").subject_seed is None


def test_device_id_checked(tmp_path: Path) -> None:
    clock = SimulatedClock()
    world = SimWorld(clock, seed=4)
    rig = load_rig(write(tmp_path, GOOD), clock, sim=Simulator(world))
    ids = {p: rig.sensors[p].device.read_device_id() for p in PLACEMENTS}
    rig.close()
    assert len(set(ids.values())) == 4
    # right ids pass, a swapped pair is caught and named
    right = GOOD
    for p in PLACEMENTS:
        right = right.replace(f'url = "sim://{p}"', f'url = "sim://{p}"\ndevice_id = "{ids[p]}"')
    load_rig(write(tmp_path, right), clock, sim=Simulator(world)).close()
    swapped = right.replace(ids["seat"], "SEAT").replace(ids["plate"], ids["seat"])
    swapped = swapped.replace("SEAT", ids["plate"])
    with pytest.raises(RigError, match=r"sensors.seat.device_id: expected .* swapped"):
        load_rig(write(tmp_path, swapped), clock, sim=Simulator(world))


def run(rig_spec: str, seconds: float, world: SimWorld) -> list[StreamItem]:
    clock = world.clock
    assert isinstance(clock, SimulatedClock)
    rig = load_rig(rig_spec, clock, sim=Simulator(world))
    items: list[StreamItem] = []
    end = clock.now_ns() + int(seconds * 1e9)
    while clock.now_ns() < end:
        items += rig.poll(0.02)
    items += rig.flush()
    return items


def test_sim_rig_batches_tile_and_nothing_is_lost() -> None:
    world = SimWorld(SimulatedClock(), seed=1)
    items = run("sim", 6.0, world)
    for p in PLACEMENTS:
        batches = [i for i in items if isinstance(i, SampleBatch) and i.placement == p]
        raw = b"".join(i.data for i in items if isinstance(i, RawChunk) and i.placement == p)
        assert [b.first_index for b in batches[1:]] == [
            b.first_index + len(b) for b in batches[:-1]]
        dur = [len(b) / 1600 for b in batches[:-1]]
        assert min(dur) >= 0.01
        assert max(dur) <= 0.1
        # every acceleration frame in the raw bytes is one sample, no more and no less
        assert sum(len(b) for b in batches) == raw.count(b"\x55\x51")
        t = np.concatenate([b.t_ns for b in batches])
        assert np.all(np.diff(t) > 0)
        assert np.median(np.diff(t)) == pytest.approx(625_000, rel=1e-3)


def test_health_warns_about_drops_and_disconnects() -> None:
    clock = SimulatedClock()
    world = SimWorld(clock, seed=2)
    rig = load_rig("sim", clock, sim=Simulator(world))
    end = clock.now_ns() + 4_000_000_000
    while clock.now_ns() < end:
        rig.poll(0.02)
    assert all(h.message == "" for h in rig.health())
    world.inject("drop", "seat", frames=16)
    world.inject("disconnect", "plate", duration_s=3.0)
    end = clock.now_ns() + 1_500_000_000
    while clock.now_ns() < end:
        rig.poll(0.02)
    health = {h.placement: h for h in rig.health()}
    assert health["seat"].suspected_drops == 16
    assert "16 samples lost" in health["seat"].message
    assert not health["plate"].connected
    assert "disconnected" in health["plate"].message
    # it comes back, and the sensor reconnects by itself
    end = clock.now_ns() + 4_000_000_000
    while clock.now_ns() < end:
        rig.poll(0.02)
    assert rig.sensors["plate"].transport.connected
    md = rig.metadata()
    assert md["seat.url"] == "sim://seat"
    assert len(md["seat.device_id"]) == 24
