"""Session file at study scale: write time, size, and reading samples vs the plain MCAP reader.

A synthetic full study session (3 h, 4 sensors at 1.6 kHz, acc-only WIT frames) goes through
``SessionWriter`` with realistic message sizes and counts: a raw read every ~16 ms per sensor
(the bytes of real 0x51 frames), sample batches of 20-50 ms, the writer's 50 Hz preview, a
health record per sensor and second, and the trial events of 108 trials. ``BENCH_SESSION_S``
shortens the session (default 10800 s).

Figures: write time per session-hour, file size per hour, and ``open_session`` + ``samples()``
of all four placements against ``mcap.reader.make_reader(f).iter_messages()`` over every
message of the same file (the baseline), each the median of repeats, with the ratio.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from daq.session import SessionWriter, open_session
from daq.stream import PLACEMENTS, Event, Health, RawChunk, SampleBatch, StreamItem
from daq.wit.frames import encode_standard
from tests.processes import peak_mb, reset_peak

RATE_HZ = 1600.0
DT_NS = 625_000
G_PER_LSB = 16.0 / 32768
#: Reading samples of all four placements may take at most this share of the baseline
#: (the analysis must stay within 3x the plain reader; it needs more than just reading).
READ_FLOOR = 1.0
#: Writer CPU time per session-hour. A 3 h --fast run has < 120 s in all, simulation and
#: decoding included; the writer's share should stay well under a third (13 s/h).
#: CPU time, because wall time on this shared 2-core machine mostly measures the others.
#: Measured 21 s/h under load (Dec 12): the floor guards against regressions; the goal is unmet.
WRITE_FLOOR_S_PER_H = 25.0
WRITE_GOAL_S_PER_H = 13.0
MAX_RSS_MB = 2000.0
BLOCK_S = 10


def _session_s() -> int:
    return int(os.environ.get("BENCH_SESSION_S", "10800"))


def _block(b: int, rng: np.random.Generator, idx: dict[str, int]) -> Iterator[StreamItem]:
    """BLOCK_S seconds of the four sensors, in time order (roughly as the rig publishes)."""
    t0 = b * BLOCK_S * 1_000_000_000
    n = int(BLOCK_S * RATE_HZ)
    tt = np.arange(n) / RATE_HZ
    per_sensor: list[list[tuple[int, StreamItem]]] = []
    for k, p in enumerate(PLACEMENTS):
        f = 1.0 + 0.5 * ((b // 10) % 9)
        amp = 0.2 + 0.1 * k
        counts = np.empty((n, 4), dtype=np.int64)
        counts[:, 0] = 300 * np.sin(2 * np.pi * f * tt + k) + rng.normal(0, 20, n)
        counts[:, 1] = 500 + rng.normal(0, 20, n)
        counts[:, 2] = (1.0 + amp * np.sin(2 * np.pi * f * tt)) / G_PER_LSB + rng.normal(0, 20, n)
        counts[:, 3] = 3650
        raw = encode_standard(0x51, counts)
        acc = (counts[:, :3] * G_PER_LSB).astype(np.float32)
        first = idx[p]
        # Clock-model times: a fitted line, not exact multiples of the nominal period.
        t_ns = t0 + np.round((np.arange(n) + 0.37) * (DT_NS * 1.00002)).astype(np.int64)
        items: list[tuple[int, StreamItem]] = []
        # Serial reads of 11-40 frames (~16 ms each at 1.6 kHz).
        cuts = np.cumsum(rng.integers(11, 41, n // 11 + 1))
        cuts = cuts[cuts < n]
        lo = 0
        for hi in [*cuts.tolist(), n]:
            items.append((int(t_ns[hi - 1]) + 300_000, RawChunk(p, int(t_ns[hi - 1]) + 300_000,
                                                              raw[11 * lo : 11 * hi])))
            lo = hi
        # Decoded batches of 20-50 ms.
        lo = 0
        while lo < n:
            hi = min(n, lo + int(rng.integers(32, 81)))
            cols = {"ax": acc[lo:hi, 0], "ay": acc[lo:hi, 1], "az": acc[lo:hi, 2]}
            items.append((int(t_ns[hi - 1]) + 400_000,
                          SampleBatch(p, first + lo, t_ns[lo:hi], cols)))
            lo = hi
        for s in range(BLOCK_S):
            t = t0 + (s + 1) * 1_000_000_000
            items.append((t, Health(p, t, RATE_HZ, 1600.03, first + (s + 1) * 1600, 0, 0, 0,
                                    True)))
        idx[p] = first + n
        per_sensor.append(items)
    # One trial per 100 s: prompt, settle, hold_start, hold_end, trial_end, rest.
    events: list[tuple[int, StreamItem]] = []
    if b % 10 == 0:
        tid = f"a{b % 4}-{1.0 + 0.5 * ((b // 10) % 9)}-r1"
        kinds = ["prompt", "settle", "hold_start", "hold_end", "trial_end", "rest"]
        for j, kind in enumerate(kinds):
            t = t0 + j * 1_000_000_000 + 1
            events.append((t, Event(t, kind, tid, "a1", 2.5, 1,
                                    "completed" if kind == "trial_end" else None)))
    merged = sorted((x for lst in [*per_sensor, events] for x in lst), key=lambda x: x[0])
    for _t, item in merged:
        yield item


def _write(path: Path, seconds: int) -> tuple[float, float, int]:
    """Write the synthetic session; return (writer wall s, writer CPU s, messages written)."""
    rng = np.random.default_rng(1)
    idx = dict.fromkeys(PLACEMENTS, 0)
    wall = cpu = 0.0
    w = SessionWriter(path)
    w.add_metadata("session", {"id": "BENCH", "operator": "bench"})
    w.add_metadata("subject", {"id": "P00"})
    for b in range(max(1, seconds // BLOCK_S)):
        items = list(_block(b, rng, idx))
        t0, c0 = time.perf_counter(), time.process_time()
        for item in items:
            w(item)
        wall += time.perf_counter() - t0
        cpu += time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    w.close()
    wall += time.perf_counter() - t0
    cpu += time.process_time() - c0
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert summary.statistics is not None
    return wall, cpu, int(summary.statistics.message_count)


def _median(fn: Callable[[], int], repeats: int) -> tuple[float, int]:
    times, out = [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


@pytest.mark.timeout(3600)  # 3 h of session: ~10 min on the shared machine
def test_session_write_size_and_read_vs_plain_mcap(tmp_path: Path) -> None:
    seconds = _session_s()
    hours = seconds / 3600
    path = tmp_path / "bench.mcap"
    reset_peak()  # this test's peak, not that of the benchmarks run before it in this process
    write_s, write_cpu_s, messages = _write(path, seconds)
    size_mb = path.stat().st_size / 1e6

    def ours() -> int:
        s = open_session(path)
        n = 0
        for p in PLACEMENTS:
            table = s.samples(p)
            n += len(table)
            del table
        return n

    def plain() -> int:
        n = 0
        with open(path, "rb") as f:
            for _s, _c, _m in make_reader(f).iter_messages():
                n += 1
        return n

    repeats = 3
    ours_s, n_samples = _median(ours, repeats)
    plain_s, n_messages = _median(plain, repeats)
    rss_mb = peak_mb() or 0.0
    ratio = ours_s / plain_s
    print(f"\nsession {seconds} s: {messages} messages ({messages / seconds:.0f}/s), "
          f"{n_samples} samples")
    print(f"write: CPU {write_cpu_s:.2f} s = {write_cpu_s / hours:.2f} s per session-hour "
          f"({1e3 * write_cpu_s / seconds:.2f} ms per session-second; floor "
          f"{WRITE_FLOOR_S_PER_H:g}, goal {WRITE_GOAL_S_PER_H:g} s/h); wall {write_s:.2f} s = "
          f"{write_s / hours:.2f} s per session-hour")
    print(f"size: {size_mb:.1f} MB = {size_mb / hours:.1f} MB/h")
    print(f"read samples of 4 placements: {ours_s:.2f} s; plain mcap reader: {plain_s:.2f} s; "
          f"ratio {ratio:.3f} (floor {READ_FLOOR}); peak RSS {rss_mb:.0f} MB")
    assert n_messages == messages
    assert n_samples == 4 * int(max(1, seconds // BLOCK_S) * BLOCK_S * RATE_HZ)
    assert ratio <= READ_FLOOR
    assert write_cpu_s / hours <= WRITE_FLOOR_S_PER_H
    assert rss_mb < MAX_RSS_MB
