"""Four simulated sensors at 1.6 kHz: pty -> pyserial -> decoder -> clock model.

Figure: CPU of this (reading) process as % of one core; floor: under 10 %, zero lost frames.
Baseline in the same run: the CPU an idle reader costs (four open ports, no data), so the
ratio shows what the stream itself adds. BENCH_SECONDS shortens the 60 s run.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from daq.clock import SystemClock
from daq.rig import Sensor
from daq.stream import PLACEMENTS, SampleBatch
from daq.transports import open_transport

ROOT = Path(__file__).resolve().parents[2]
SECONDS = float(os.environ.get("BENCH_SECONDS", "60"))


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


def _read(paths: list[str], seconds: float) -> tuple[float, int, int, int]:
    clock = SystemClock()
    sensors = [Sensor(p, open_transport(f"serial://{path}?baud=921600", clock), 1600.0)
               for p, path in zip(PLACEMENTS, paths, strict=True)]
    for s in sensors:  # start counting from a clean frame boundary
        s.poll(0.1)
    n = [0] * 4
    t0, c0 = time.monotonic(), time.process_time()
    while time.monotonic() - t0 < seconds:
        for i, s in enumerate(sensors):
            n[i] += sum(len(b) for b in s.poll(0.0) if isinstance(b, SampleBatch))
        time.sleep(0.02)  # the rig's polling cadence
    cpu = (time.process_time() - c0) / (time.monotonic() - t0)
    errors = sum(s.decoder.stats.checksum_errors for s in sensors)
    drops = sum(s.clock_model.suspected_drops for s in sensors)
    for s in sensors:
        s.close()
    return cpu, min(n), errors, drops


def test_four_sensors_through_pty() -> None:
    procs, paths = _devices("1600")
    try:
        runs = [_read(paths, SECONDS / 3) for _ in range(3)]
    finally:
        for p in procs:
            p.terminate()
            p.wait(timeout=10)
    cpu = statistics.median(r[0] for r in runs)
    idle_procs, idle_paths = _devices("0.2")
    try:
        idle = _read(idle_paths, min(5.0, SECONDS / 3))[0]
    finally:
        for p in idle_procs:
            p.terminate()
            p.wait(timeout=10)
    samples = min(r[1] for r in runs)
    errors = sum(r[2] for r in runs)
    drops = sum(r[3] for r in runs)
    print(f"\npty bench: {SECONDS:g} s, 4 x 1600 Hz: CPU {100 * cpu:.1f} % of one core "
          f"(median of 3), idle baseline {100 * idle:.1f} %, ratio {cpu / max(idle, 1e-4):.1f}x; "
          f"min samples per sensor per run {samples}, checksum errors {errors}, "
          f"suspected drops {drops}")
    assert errors == 0
    assert drops == 0
    assert samples >= 0.98 * 1600 * SECONDS / 3
    assert cpu < 0.10
