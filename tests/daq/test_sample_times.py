"""Clock model on jittered, bursty arrivals with a known drop."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from daq.sample_times import SampleTimeModel


def arrivals(
    rate_hz: float,
    seconds: float,
    *,
    drop_at: tuple[int, ...] = (),
    seed: int = 1,
    poll_s: float = 0.002,
    stall_every_s: float = 1.0,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Reads (t_host_ns, n_samples) of a device sending one USB packet per ms.

    Returns the reads and the true generation times of the delivered samples.
    """
    rng = np.random.default_rng(seed)
    n = int(rate_hz * seconds)
    t_true = (np.arange(n) / rate_hz * 1e9).astype(np.int64) + 5_000_000_000
    keep = np.ones(n, bool)
    keep[list(drop_at)] = False
    # samples leave in 1 ms packets; each packet reaches the host after a random latency
    packet = (t_true // 1_000_000) + 1
    latency = rng.exponential(1e6, size=packet.max() + 1) + 200_000
    arrive = packet * 1_000_000 + latency[packet]
    # the host polls every poll_s, and now and then stalls for 30 ms (bursty arrivals)
    polls = np.arange(t_true[0], t_true[-1] + 0.1e9, poll_s * 1e9)
    stall = (polls % (stall_every_s * 1e9)) < 30e6
    polls = polls[~stall]
    read_of = np.searchsorted(polls, arrive[keep])
    ok = read_of < polls.size
    read_of = read_of[ok]
    reads, counts = np.unique(read_of, return_counts=True)
    t_host = polls[reads].astype(np.int64) + rng.integers(0, 50_000, reads.size)
    return t_host, counts.astype(np.int64), t_true[keep][ok]


def feed(model: SampleTimeModel, t_host: NDArray[np.int64],
         n: NDArray[np.int64]) -> NDArray[np.int64]:
    # about 20 polls a second, as the rig does
    out = []
    for block in np.array_split(np.arange(t_host.size), max(1, t_host.size // 25)):
        out.append(model.update(t_host[block], n[block]))
    return np.concatenate(out)


def test_jittered_bursty_arrivals_give_steady_times_and_one_drop() -> None:
    rate = 1600.0 * (1 + 80e-6)  # the device crystal runs 80 ppm fast
    t_host, n, t_true = arrivals(rate, 20.0, drop_at=(16_000,))
    model = SampleTimeModel(1600.0)
    t = feed(model, t_host, n)
    assert t.size == t_true.size
    assert model.suspected_drops == 1
    assert model.rate_hz == pytest.approx(rate, rel=20e-6)
    assert np.all(np.diff(t) > 0)
    err = (t - t_true).astype(np.float64)
    settled = np.arange(t.size) > 4 * 1600  # after the fit has settled
    err = err[settled]
    # the drop is confirmed only once the floor has stayed up for after_s (2 s): samples
    # between the drop and that moment keep the times they were given, one period early
    k = np.nonzero(settled)[0]
    far_from_drop = (k < 16_000 - 800) | (k > 16_000 + 2.5 * 1600)
    err_ok = err[far_from_drop]
    # a constant latency offset is unknowable; the scatter around it must be far below a
    # sample period, although single reads arrive up to 30 ms late
    assert np.percentile(np.abs(err_ok - np.median(err_ok)), 99) < 0.3e6
    # and the gap shows in the times: one period more between the samples around the drop
    gaps = np.diff(t)
    big = int(np.argmax(gaps))
    assert 16_000 <= big < 16_000 + 2.5 * 1600
    assert gaps[big] == pytest.approx(2 / rate * 1e9, rel=0.1)


def test_no_false_drops_without_loss() -> None:
    t_host, n, _ = arrivals(1600.0, 20.0, seed=7)
    model = SampleTimeModel(1600.0)
    feed(model, t_host, n)
    assert model.suspected_drops == 0
    # within 0.2 %: the rate an operator reads must not be off by a read's worth of samples
    assert model.delivered_hz() == pytest.approx(1600.0, rel=0.002)
    between_reads = int(t_host[-1]) + 20_000_000
    assert model.delivered_hz(between_reads) == pytest.approx(1600.0, rel=0.002)


def test_rate_far_below_configured_is_not_taken_for_drops() -> None:
    # a part that silently fell back to 200 Hz while 1600 Hz was configured
    t_host, n, _ = arrivals(200.0, 10.0, seed=3)
    model = SampleTimeModel(1600.0)
    feed(model, t_host, n)
    assert model.rate_hz == pytest.approx(200.0, rel=1e-3)
    assert model.delivered_hz() == pytest.approx(200.0, rel=0.005)
    assert model.suspected_drops == 0


def test_a_burst_of_lost_frames_counts_each_sample() -> None:
    lost = tuple(range(9_000, 9_005))
    t_host, n, _ = arrivals(1600.0, 12.0, drop_at=lost, seed=5)
    model = SampleTimeModel(1600.0)
    feed(model, t_host, n)
    assert model.suspected_drops == 5


@pytest.mark.parametrize("first", [800, 1600])
def test_a_burst_lost_before_any_stretch_is_judged_is_counted_once(first: int) -> None:
    # lost 0.5 s or 1 s in, before the first stretch can be judged: the line was fitted
    # across the step, and must not count its tilt as drops (this counted 101-104)
    lost = tuple(range(first, first + 50))
    t_host, n, t_true = arrivals(1600.0, 12.0, drop_at=lost, seed=2)
    model = SampleTimeModel(1600.0)
    t = feed(model, t_host, n)
    assert model.suspected_drops == 50
    assert model.rate_hz == pytest.approx(1600.0, rel=20e-6)
    err = (t - t_true).astype(np.float64)[t_true > t_true[0] + 6e9]
    assert np.abs(err - np.median(err)).max() < 0.5 / 1600 * 1e9


def test_delivered_rate_falls_when_silent() -> None:
    t_host, n, _ = arrivals(1600.0, 3.0)
    model = SampleTimeModel(1600.0)
    feed(model, t_host, n)
    assert model.delivered_hz(int(t_host[-1]) + 10_000_000_000) == 0.0
    # silent for the second half of the 5 s window: about half the rate
    assert model.delivered_hz(int(t_host[-1]) + 1_000_000_000, over_s=2.0) == pytest.approx(
        800.0, rel=0.05)
    with pytest.raises(ValueError, match="positive"):
        SampleTimeModel(0.0)


def beating_reads(
    seconds: float, *, drop_at: tuple[int, ...] = (), seed: int = 11
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """A device writing its due samples every ~5 ms, a host reading every ~20 ms + jitter.

    The two cadences beat, so which write a read just missed wanders slowly; now and then
    a latency burst holds a read back by up to 30 ms.
    """
    rng = np.random.default_rng(seed)
    rate = 1600.0 * (1 + 30e-6)
    writes = np.cumsum(rng.normal(5.08e6, 0.15e6, int(seconds / 5e-3) + 10)) + 1e9
    n_samples = int((writes[-1] - 1e9) * rate / 1e9)
    gen = 1e9 + np.arange(n_samples) / rate * 1e9
    keep = np.ones(n_samples, bool)
    keep[list(drop_at)] = False
    # each sample leaves with the first write after it was generated
    sent_at = writes[np.searchsorted(writes, gen)[keep].clip(0, writes.size - 1)]
    gaps = 20.2e6 + rng.exponential(0.3e6, int(seconds / 0.02) + 10)
    burst = rng.random(gaps.size) < 0.01
    gaps[burst] += rng.uniform(2e6, 30e6, int(burst.sum()))
    reads = np.cumsum(gaps) + 1e9
    which = np.searchsorted(reads, sent_at + 50e3)
    ok = which < reads.size
    idx, counts = np.unique(which[ok], return_counts=True)
    return reads[idx].astype(np.int64), counts.astype(np.int64)


@pytest.mark.slow
def test_beating_read_and_write_cadences_give_no_false_drops() -> None:
    t_host, n = beating_reads(600.0)
    model = SampleTimeModel(1600.0)
    t = feed(model, t_host, n)
    assert model.suspected_drops == 0
    settled = t[4 * 1600 :]
    assert np.diff(settled).max() < 1.5 / 1600 * 1e9


@pytest.mark.parametrize("lost", [(40_000,), tuple(range(40_000, 40_003))])
def test_beating_cadences_still_show_real_drops(lost: tuple[int, ...]) -> None:
    t_host, n = beating_reads(40.0, drop_at=lost)
    model = SampleTimeModel(1600.0)
    feed(model, t_host, n)
    assert model.suspected_drops == len(lost)


def test_beating_cadences_never_count_more_than_a_burst_lost_early() -> None:
    # 50 samples lost 1 s in: the known limit is that they may go uncounted, never over
    t_host, n = beating_reads(40.0, drop_at=tuple(range(1_600, 1_650)), seed=1)
    model = SampleTimeModel(1600.0)
    feed(model, t_host, n)
    assert model.suspected_drops <= 50


def test_a_silence_shows_as_a_gap_at_once() -> None:
    # a disconnect of 1.5 s under beating cadences, where small steps take 8 s to judge:
    # the gap must still show in the times within a fraction of a second
    lost = tuple(range(40_000, 40_000 + 2_400))
    t_host, n = beating_reads(40.0, drop_at=lost)
    model = SampleTimeModel(1600.0)
    t = feed(model, t_host, n)
    assert model.suspected_drops == pytest.approx(2_400, abs=2)
    gaps = np.diff(t)
    big = int(np.argmax(gaps))
    assert gaps[big] > 1e9
    # counted in samples received after the silence, the gap comes within 0.5 s
    assert 40_000 <= big < 40_000 + 800
    assert np.all(gaps > 0)


@pytest.mark.parametrize("poll_s", [0.02, 0.05, 0.1])
def test_delivered_rate_is_not_biased_by_the_read_cadence(poll_s: float) -> None:
    # the rig polls every 50 ms: dividing by host time would read about 1 % high or low
    rate = 1600.0 * (1 - 25e-6)
    t_host, n, _ = arrivals(rate, 12.0, poll_s=poll_s, seed=11)
    model = SampleTimeModel(1600.0)
    feed(model, t_host, n)
    for now in (int(t_host[-1]), int(t_host[-1]) + int(poll_s * 0.9e9)):
        assert model.delivered_hz(now) == pytest.approx(rate, rel=5e-4)
