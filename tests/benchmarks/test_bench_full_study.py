"""Benchmark: the full study (protocols/paper.toml) on the simulated rig with ``--fast``.

Issue 4's target: 108 trials, about 3 h of session at 4 × 1.6 kHz, in under 2 minutes on this
2-core machine; issue 10's: 200x real time (session seconds per wall second), printed beside.
The whole command is timed as a user would time it (interpreter start, imports,
the run, the file closed), ``REPEATS`` times in turn, and the median is compared with the
target. The correctness of the same run (108 completed trials, no lost sample) is checked by
the slow test ``tests/protocols/test_run_sim.py::test_full_paper_study_fast``.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

from daq.session import open_session

REPEATS = 3
TARGET_S = 120.0
SPEED_TARGET = 200.0  #: issue 10: session seconds per wall second
ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(3600)
def test_bench_full_study_fast(tmp_path: Path) -> None:
    walls: list[float] = []
    for i in range(REPEATS):
        out = tmp_path / f"paper{i}.mcap"
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "daq", "run", "paper", "--rig", "sim:3",
                        "--subject", "S03", "--fast", "--out", str(out)], check=True,
                       capture_output=True, cwd=ROOT)
        walls.append(time.perf_counter() - t0)
        s = open_session(out)
        assert sum(t.status == "completed" for t in s.trials()) == 108
        session_s = (max(e.t_ns for e in s.events) - min(e.t_ns for e in s.events)) / 1e9
        out.unlink()
    wall = statistics.median(walls)
    print(f"\nfull study --fast: {session_s / 3600:.2f} h of session in {wall:.0f} s wall "
          f"(median of {REPEATS}: {', '.join(f'{w:.0f}' for w in walls)} s); target "
          f"{TARGET_S:.0f} s: {wall / TARGET_S:.2f} x the target")
    speed = session_s / wall
    print(f"  {speed:.0f}x real time (session seconds per wall second; issue 10's target "
          f"{SPEED_TARGET:.0f}x: {'met' if speed >= SPEED_TARGET else 'NOT met'}); shared "
          "machine")
    assert wall < TARGET_S
