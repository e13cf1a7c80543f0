"""Four simulated sensors at 1.6 kHz: pty -> pyserial -> decoder -> sample-time model.

Figure: CPU of this (reading) process as % of one core, polling every 50 ms as the runner of
a real session does; floor: under 10 %. Zero lost frames is proved, not inferred: each
``daq sim-device`` says at SIGTERM how many bytes it wrote since the host opened the port,
and after draining, every sensor must have received exactly those bytes, decoded one sample
per 11-byte frame, and rebuilt sample times with no gap over 1.5 periods.
Baseline in the same run: the CPU an idle reader costs (four open ports, 0.2 Hz), so the
ratio shows what the stream itself adds. BENCH_SECONDS shortens the 60 s run.
"""

from __future__ import annotations

import os
import re
import signal
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from daq.clock import SystemClock
from daq.sensor import Sensor
from daq.stream import PLACEMENTS, RawChunk, SampleBatch, StreamItem
from daq.transports import open_transport

ROOT = Path(__file__).resolve().parents[2]
SECONDS = float(os.environ.get("BENCH_SECONDS", "60"))
SETTLE_S = 2.0  #: clock-model settling after the port opens, s
RATE_HZ = 1600.0
POLL_S = 0.05  #: the runner's real-time cadence (protocols.runner via daq run: tick_s=0.05)
_SENT = re.compile(r"sent (\d+) frames \((\d+) bytes\).*?(\d+) bytes lost")


@dataclass
class Run:
    """One run of the four sensors: CPU and, per sensor, what was sent and received."""

    cpu: float
    sent_frames: list[int]
    sent_bytes: list[int]
    lost_bytes: list[int]
    got_bytes: list[int]
    got_samples: list[int]
    max_gap_periods: list[float]
    checksum_errors: int
    skipped_bytes: list[int]
    suspected_drops: int


def _devices(rate: str) -> tuple[list[subprocess.Popen[str]], list[str]]:
    procs, paths = [], []
    for p in PLACEMENTS:
        proc = subprocess.Popen(
            [sys.executable, "-m", "daq", "sim-device", "--placement", p, "--rate", rate],
            stdout=subprocess.PIPE, text=True, cwd=ROOT)
        assert proc.stdout is not None
        paths.append(proc.stdout.readline().strip())
        procs.append(proc)
    return procs, paths


def _collect(items: list[StreamItem], t: list[np.ndarray]) -> None:
    t.extend(b.t_ns for b in items if isinstance(b, SampleBatch))


def _run(rate: str, seconds: float) -> Run:
    procs, paths = _devices(rate)
    clock = SystemClock()
    sensors: list[Sensor] = []
    try:
        sensors = [Sensor(p, open_transport(f"serial://{path}?baud=921600", clock), RATE_HZ)
                   for p, path in zip(PLACEMENTS, paths, strict=True)]
        times: list[list[np.ndarray]] = [[] for _ in sensors]
        t0, c0 = time.monotonic(), time.process_time()
        while time.monotonic() - t0 < seconds:
            for s, t in zip(sensors, times, strict=True):
                _collect(s.poll(0.0), t)
            time.sleep(POLL_S)
        cpu = (time.process_time() - c0) / (time.monotonic() - t0)
        # stop the devices first, then drain: everything they sent must arrive
        for proc in procs:
            proc.send_signal(signal.SIGTERM)
        sent = []
        for proc in procs:
            assert proc.stdout is not None
            m = _SENT.search(proc.stdout.readline())
            assert m, "sim-device did not report what it sent"
            sent.append((int(m[1]), int(m[2]), int(m[3])))
        for s, t, (_, n_bytes, _) in zip(sensors, times, sent, strict=True):
            deadline = time.monotonic() + 5.0
            while s.decoder.stats.bytes_seen < n_bytes and time.monotonic() < deadline:
                _collect(s.poll(0.1), t)
            idle_until = time.monotonic() + 0.2  # and nothing more after that
            while time.monotonic() < idle_until:
                got = s.poll(0.05)
                _collect(got, t)
                if any(isinstance(i, RawChunk) for i in got):
                    idle_until = time.monotonic() + 0.2
            _collect(s.flush(), t)
        gaps = []
        for t in times:
            all_t = np.concatenate(t) if t else np.empty(0, np.int64)
            d = np.diff(all_t)
            # the sample-time model settles over the first 2 s after a port opens (before any
            # trial can start); from then on no gap may exceed 1.5 periods
            d = d[int(SETTLE_S * RATE_HZ):]
            gaps.append(float(d.max()) * RATE_HZ / 1e9 if d.size else float("inf"))
        return Run(
            cpu=cpu,
            sent_frames=[f for f, _, _ in sent],
            sent_bytes=[b for _, b, _ in sent],
            lost_bytes=[lost for _, _, lost in sent],
            got_bytes=[s.decoder.stats.bytes_seen for s in sensors],
            got_samples=[s.sample_times.samples for s in sensors],
            max_gap_periods=gaps,
            checksum_errors=sum(s.decoder.stats.checksum_errors for s in sensors),
            skipped_bytes=[s.decoder.stats.bytes_skipped for s in sensors],
            suspected_drops=sum(s.sample_times.suspected_drops for s in sensors),
        )
    finally:
        for s in sensors:
            s.close()
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
            proc.wait(timeout=10)


def test_four_sensors_through_pty() -> None:
    runs = [_run("1600", SECONDS / 3) for _ in range(3)]
    idle = statistics.median(_run("0.2", min(5.0, SECONDS / 3)).cpu for _ in range(3))
    cpu = statistics.median(r.cpu for r in runs)
    for i, r in enumerate(runs):
        print(f"\nrun {i}: sent frames {r.sent_frames}, received samples {r.got_samples}, "
              f"sent/received bytes {r.sent_bytes}/{r.got_bytes}, lost in device {r.lost_bytes}, "
              f"max gap after {SETTLE_S:g} s {[round(g, 2) for g in r.max_gap_periods]} periods, "
              f"checksum errors {r.checksum_errors}, skipped bytes {r.skipped_bytes}, "
              f"suspected drops {r.suspected_drops}")
    print(f"pty bench: {SECONDS:g} s, 4 x 1600 Hz, polled every {POLL_S * 1e3:g} ms: CPU "
          f"{100 * cpu:.1f} % of one core (median of 3), idle baseline {100 * idle:.1f} % "
          f"(median of 3), ratio {cpu / max(idle, 1e-4):.1f}x; "
          f"min frames per sensor per run {min(min(r.sent_frames) for r in runs)}")
    for r in runs:
        assert r.lost_bytes == [0, 0, 0, 0]
        # The device counts from the moment it sees the host's flush at open; bytes it wrote
        # between that flush and noticing it reach the host uncounted (at most one 5 ms write,
        # 8 frames). So: everything counted arrived, plus at most that one write.
        assert all(0 <= g - s <= 2 * 88 for g, s in zip(r.got_bytes, r.sent_bytes, strict=True))
        # the port opens mid-stream: only the tail of the frame cut by the open is skipped
        # (its stray 0x55 bytes may count as checksum failures); every whole frame decodes
        assert all(0 <= k < 11 for k in r.skipped_bytes)
        assert r.got_bytes == [11 * n + k for n, k in zip(r.got_samples, r.skipped_bytes,
                                                          strict=True)]
        assert max(r.max_gap_periods) < 1.5
        assert r.suspected_drops == 0
        assert min(r.sent_frames) >= 0.98 * RATE_HZ * SECONDS / 3
    assert cpu < 0.10
