"""The sample-time model on a simulated WT9011G4K's bytes, through the real decoder."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from daq.clock import SimulatedClock
from daq.sample_times import SampleTimeModel
from daq.sim import SimDevice, SimWorld
from daq.sim.device import BITS_PER_BYTE, LATENCY_S
from daq.wit.decoder import Decoder

RATE_HZ = 1600.0
PERIOD_NS = 1e9 / RATE_HZ


def corrupt_stream(at_s: float, frames: int, seconds: float) -> tuple[
        SampleTimeModel, NDArray[np.float64], NDArray[np.int64], int]:
    """The plate's stream with ``frames`` corrupt frames ``at_s`` in, read every ~50 ms.

    Returns the model, each received sample's time error (emitted less generated, less the
    link's constant latency, ns), the samples' generation times and the loss's time (ns).
    """
    clock = SimulatedClock(0)
    world = SimWorld(clock, rate_hz=RATE_HZ, seed=1)
    dev = SimDevice(world, "plate", rate_hz=RATE_HZ)
    k0 = world.index_at("plate", clock.now_ns())  # the device's first output tick
    fault = world.inject("corrupt", "plate", at_s=at_s, frames=frames)
    decoder, model = Decoder(), SampleTimeModel(RATE_HZ)
    rng = np.random.default_rng(3)
    times = []
    while clock.now_ns() < seconds * 1e9:
        clock.sleep(0.05 + rng.uniform(0, 0.002))  # the rig's poll, with scheduling jitter
        reads = dev.poll_reads(4096)
        dec, n = decoder.feed_reads([data for _, data in reads])
        if dec.n_samples:
            times.append(model.update([t for t, _ in reads], n))
    t = np.concatenate(times)
    # the lost samples are the first `frames` ticks taken at or after the fault's start
    k = k0 + np.arange(t.size + frames)
    gen = world.sample_times_ns("plate", k)
    first = int(np.searchsorted(gen, fault.t_ns))
    gen = np.delete(gen, np.arange(first, first + frames))
    latency = LATENCY_S * 1e9 + dev.bytes_per_tick() * BITS_PER_BYTE / dev.settings.baud * 1e9
    err = (t - gen).astype(np.float64) - latency
    return model, err, gen, int(gen[first])


@pytest.mark.parametrize(("at_s", "frames"), [(1.0, 50), (1.0, 5), (3.0, 50), (10.0, 5)])
def test_lost_frames_are_counted_once_and_the_times_recover(at_s: float, frames: int) -> None:
    model, err, gen, lost_ns = corrupt_stream(at_s, frames, 30.0)
    assert model.suspected_drops == frames
    # a sample is stamped wrong by more than a period only until the loss is counted (the
    # post stretch and a confirmation; no step is judged in the first 3 s) and the refit's
    # jump is slewed away: never more than 3 s after the loss or 5 s into the stream
    wrong = gen[np.abs(err) > PERIOD_NS]
    assert wrong.size == 0 or wrong.max() < max(lost_ns + 3e9, gen[0] + 5e9)
    assert np.abs(err[gen > gen[-1] - 5e9]).max() < 0.5 * PERIOD_NS
