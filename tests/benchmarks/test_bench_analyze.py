"""Benchmark: `analyze` on a full study session vs the plain MCAP reader on the same file.

The session (protocols/paper.toml: 108 trials, 1.6 kHz, 4 sensors) is recorded with
``daq run paper --fast`` into a tmp dir. Floors: analysis ≤ 3× the read time (goal 2×) and
≤ 2 GB peak memory. Each figure is the median of several repeats, measured in this run.
"""

from __future__ import annotations

import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

REPEATS = 3


@pytest.fixture(scope="module")
def paper_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("bench") / "paper.mcap"
    subprocess.run([sys.executable, "-m", "daq", "run", "paper", "--rig", "sim:1", "--subject",
                    "B01", "--fast", "--yes", "--out", str(path)], check=True,
                   capture_output=True)
    return path


def _read_all(path: Path) -> int:
    n = 0
    with path.open("rb") as f:
        for _ in make_reader(f).iter_messages():
            n += 1
    return n


def _child(code: str) -> tuple[float, float]:
    """Run ``code`` in a fresh interpreter; returns (seconds, peak RSS in MB) of that child."""
    prog = ("import resource, time\nt = time.perf_counter()\n" + code
            + "\nprint(time.perf_counter() - t, "
              "resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)")
    out = subprocess.run([sys.executable, "-c", prog], check=True, capture_output=True,
                         text=True).stdout.split()
    return float(out[-2]), float(out[-1])


def test_bench_analyze_vs_plain_read(paper_session: Path, tmp_path: Path) -> None:
    read_s, analyze_s, rss = [], [], []
    for i in range(REPEATS):
        t = time.perf_counter()
        n = _read_all(paper_session)
        read_s.append(time.perf_counter() - t)
        s, mb = _child("from analysis.trials import analyze_session\n"
                       "from analysis.session_report import write_session_report\n"
                       f"write_session_report(analyze_session({str(paper_session)!r}), "
                       f"{str(tmp_path / f'r{i}')!r})")
        analyze_s.append(s)
        rss.append(mb)
    read, ana = statistics.median(read_s), statistics.median(analyze_s)
    ratio = ana / read
    size_mb = paper_session.stat().st_size / 1e6
    print(f"\nanalyze (full report) on a 108-trial 1.6 kHz session ({size_mb:.0f} MB, "
          f"{n} messages): {ana:.2f} s; plain mcap read {read:.2f} s; ratio {ratio:.2f}x "
          f"(floor 3x, goal 2x); peak RSS {max(rss):.0f} MB (floor 2048 MB); "
          f"parent maxrss {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    assert ratio <= 3.0
    assert max(rss) <= 2048
