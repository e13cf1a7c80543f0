"""The simulator's rig faults (daq/sim/faults.py), read back from the world and the device."""

from __future__ import annotations

import numpy as np
import pytest

from daq.clock import SimulatedClock
from daq.sim import SimDevice, SimWorld
from daq.stream import PLACEMENTS


def world() -> SimWorld:
    return SimWorld(SimulatedClock(0), rate_hz=400.0)


def test_upside_down_reads_gravity_with_the_other_sign() -> None:
    w = world()
    k = np.arange(400)
    before = w.specific_force_g("forehead", k).mean(axis=0)
    w.inject("upside_down", "forehead")
    after = w.specific_force_g("forehead", k).mean(axis=0)
    assert after == pytest.approx(-before, abs=1e-9)
    assert np.linalg.det(w.rotation["forehead"]) == pytest.approx(1.0)  # still a rotation


def test_a_tap_reaches_every_patch_at_the_same_instant() -> None:
    w = world()
    w.inject("tap", "plate", at_s=0.5, amplitude_g=1.0, width_s=0.025)
    peaks = []
    for p in PLACEMENTS:
        t = np.arange(w.index_at(p, 1_000_000_000))
        ts = w.sample_times_ns(p, t)
        v = w.specific_force_g(p, t) @ w.rotation[p][2]  # along gravity
        peaks.append(ts[int(np.argmax(v))])
        assert v.max() == pytest.approx(2.0, abs=0.02)  # 1 g at rest + the 1 g pulse, sampled
    assert max(peaks) - min(peaks) < 2.6e6  # one sample period (2.5 ms) of each own grid


def test_loose_patch_cuts_the_downward_motion_and_the_seat_lags() -> None:
    w = world()
    w.motor.set_frequency(4.0)
    w.motor.start()
    w.inject("loose", "plate", clip_g=0.05)
    w.inject("seat_decoupled", "seat", gain=0.5, lag_deg=30.0)
    t = w.sample_times_ns("plate", np.arange(2000, 4000))
    plate = w.vertical_at_g("plate", t)
    assert plate.max() == pytest.approx(0.193, abs=0.003)  # 3 mm at 4 Hz
    k = np.arange(2000, 4000)
    loose = w.specific_force_g("plate", k) @ w.rotation["plate"][2] - 1.0
    assert loose.min() == pytest.approx(-0.05, abs=1e-9)
    seat = w.vertical_at_g("seat", t)
    assert np.abs(seat).max() == pytest.approx(0.5 * np.abs(plate).max(), rel=0.01)


def test_noisy_part_has_ten_times_the_noise() -> None:
    w = world()
    k = np.arange(4000)
    calm = w.measured_g("plate", k) - w.specific_force_g("plate", k)
    w.inject("noisy", "plate", factor=10.0)
    noisy = w.measured_g("plate", k) - w.specific_force_g("plate", k)
    assert noisy.std() / calm.std() == pytest.approx(10.0, rel=0.01)


def test_drift_delays_the_bytes_and_silent_sends_none() -> None:
    got = {}
    for drift in (False, True):
        clock = SimulatedClock(0)
        w = SimWorld(clock, rate_hz=400.0)
        dev = SimDevice(w, "seat", rate_hz=400.0)
        if drift:
            w.inject("drift", "seat", ms_per_min=60.0)  # 1 ms more delay every second
        clock.sleep(10.0)
        got[drift] = sum(len(d) for _, d in dev.poll_reads(1 << 20))
    # at 10 s the link is 10 ms late: 4 ticks of 11 bytes at 400 Hz are still on their way
    assert got[False] - got[True] == pytest.approx(44, abs=11)
    w.inject("silent", "seat")
    clock.sleep(2.0)
    dev.poll_reads(1 << 20)  # what was due before the silence
    clock.sleep(2.0)
    assert dev.poll_reads(1 << 20) == []
    assert dev.connected
