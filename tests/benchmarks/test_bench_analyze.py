"""Benchmark: `analyze` on a full study session vs the plain MCAP reader on the same file.

The session (protocols/paper.toml: 108 trials at 1.6 kHz, 4 sensors, ~3.2 h, ~0.5 GB) is
recorded once with ``daq run paper --rig sim --subject S01 --fast --yes`` (~2 min) and cached
as ``out/bench/paper.mcap``; delete it to record it again. Then, interleaved so that the load
of this shared machine hits both alike, each repeated ``REPEATS`` times (median):

- baseline: ``mcap.reader.make_reader(f).iter_messages()`` over every message, decoding nothing;
- ``analyze paper.mcap --out DIR`` as a subprocess (interpreter start, imports, the full report),
  its wall time and its own peak RSS (``os.wait4`` gives the rusage of that one child).

Floors: analyze ≤ 3× the read time (goal 2×) and ≤ 2 GB peak RSS.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

REPEATS = 3
RATIO_FLOOR = 3.0
RATIO_GOAL = 2.0
RSS_FLOOR_MB = 2048.0
ROOT = Path(__file__).resolve().parents[2]
CACHE = ROOT / "out" / "bench" / "paper.mcap"


@pytest.fixture(scope="module")
def paper_session() -> Path:
    """The cached full study session, recorded on first use."""
    if CACHE.exists() and CACHE.stat().st_size > 100e6:
        return CACHE
    CACHE.parent.mkdir(parents=True, exist_ok=True)
    part = CACHE.with_suffix(".part.mcap")
    subprocess.run([sys.executable, "-m", "daq", "run", "paper", "--rig", "sim", "--subject",
                    "S01", "--fast", "--yes", "--out", str(part)], check=True,
                   capture_output=True, cwd=ROOT)
    # Renamed only when complete, so an interrupted recording is never taken as the cache.
    part.replace(CACHE)
    return CACHE


def _plain_read(path: Path) -> tuple[float, int]:
    t = time.perf_counter()
    n = 0
    with path.open("rb") as f:
        for _ in make_reader(f).iter_messages():
            n += 1
    return time.perf_counter() - t, n


def _analyze(path: Path, out: Path) -> tuple[float, float]:
    """Wall time (s) and peak RSS (MB) of one ``analyze PATH --out OUT`` subprocess."""
    t = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "analysis", str(path), "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
    _pid, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode() if proc.stderr else ""
    if proc.stderr:
        proc.stderr.close()
    assert proc.returncode == 0, err
    return wall, usage.ru_maxrss / 1024  # ru_maxrss is in KiB on Linux


@pytest.mark.timeout(3600)
def test_bench_analyze_vs_plain_read(paper_session: Path, tmp_path: Path) -> None:
    read_s: list[float] = []
    ana_s: list[float] = []
    rss_mb: list[float] = []
    n = 0
    for i in range(REPEATS):
        s, n = _plain_read(paper_session)
        read_s.append(s)
        s, mb = _analyze(paper_session, tmp_path / f"r{i}")
        ana_s.append(s)
        rss_mb.append(mb)
    read, ana = statistics.median(read_s), statistics.median(ana_s)
    ratio = ana / read
    size_mb = paper_session.stat().st_size / 1e6
    runs_a, runs_r = (", ".join(f"{x:.1f}" for x in v) for v in (ana_s, read_s))
    print(f"\nanalyze on a 108-trial 1.6 kHz session ({size_mb:.0f} MB, {n} messages), "
          f"median of {REPEATS}: analyze {ana:.1f} s (runs {runs_a}); "
          f"plain mcap read {read:.1f} s (runs {runs_r}); "
          f"ratio {ratio:.2f}x (floor {RATIO_FLOOR:g}x, goal {RATIO_GOAL:g}x); "
          f"peak RSS {max(rss_mb):.0f} MB (floor {RSS_FLOOR_MB:.0f} MB)")
    assert ratio <= RATIO_FLOOR
    assert max(rss_mb) <= RSS_FLOOR_MB
