"""Byte generation of the simulated rig is fast enough for a 3-hour study in seconds."""

from __future__ import annotations

import time

import numpy as np
import pytest

from daq.clock import SimulatedClock
from daq.sim import SimDevice, SimWorld
from daq.stream import PLACEMENTS


@pytest.mark.slow
def test_a_3_hour_study_at_4_x_1600_hz_generates_in_well_under_a_minute() -> None:
    clock = SimulatedClock()
    world = SimWorld(clock, lambda p, f: np.full(np.shape(f), 2.0 + 0j), seed=1)
    devices = [SimDevice(world, p) for p in PLACEMENTS]
    simulated_s = 900.0  # a twelfth of the study, timed and scaled up
    n_bytes = 0
    t0 = time.process_time()
    for i in range(int(simulated_s / 0.1)):
        if i % 450 == 0:  # a new trial every 45 s: exciter changes discard the look-ahead
            world.motor.set_frequency(1.0 + (i // 450) % 9 * 0.5)
            world.motor.start()
        clock.sleep(0.1)
        n_bytes += sum(len(d.poll()) for d in devices)
    elapsed = time.process_time() - t0
    study_s = elapsed * 10800 / simulated_s
    print(f"\nsim rig: 3 h x 4 devices at 1.6 kHz in {study_s:.1f} s of CPU (extrapolated)")
    assert n_bytes == pytest.approx(4 * 11 * 1600 * simulated_s, rel=1e-3)
    assert study_s < 60
