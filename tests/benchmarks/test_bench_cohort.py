"""Benchmark: a cohort on two cores (issue 13; the demo: issue 10 section 4).

Every figure is a whole process, as a user runs it, and every ratio is measured in the same
run (the machine may be shared: each command's load is printed beside it).

- ``analyze demo`` (8 simulated subjects recorded and analysed, the reports): ``--jobs 1``
  against ``--jobs 2``. Target: 2 workers <= 90 s on a slow 2-core machine.
- ``analyze group`` on 24 simulated subjects of the demo protocol (recorded once, on two
  workers, into ``out/bench/cohort24``; delete it to record them again): ``--jobs 1`` against
  ``--jobs 2``, both ``--no-cache``. Target >= 1.8x.
- The cache: ``analyze group --jobs 2`` with an empty cache, then again after adding a 25th
  subject. Target: the re-run <= 1/10 of the first run.

Before the 2-against-1 figures it prints the CPU this terminal session gets now for one busy
process and for two: Linux gives each session its share (autogroup scheduling), so on a
machine shared with other sessions, two workers may get no more CPU than one, and the ratio
says so beside the figure.
"""

from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "out" / "bench"
COHORT = BENCH / "cohort24"
SUBJECTS = 24
SPEEDUP_TARGET = 1.8
RERUN_TARGET = 0.10
ANALYZE = [sys.executable, "-m", "analysis"]


BURN = "import time\nt = time.monotonic()\nwhile time.monotonic() - t < 4: pass"


def _cores_for(n: int) -> float:
    """The cores ``n`` busy processes get together here (CPU seconds over wall seconds)."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    procs = [subprocess.Popen([sys.executable, "-c", BURN]) for _ in range(n)]
    for p in procs:
        p.wait()
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return cpu / (time.monotonic() - t0)


def _share() -> None:
    """What two workers can gain on this machine now: the kernel gives each terminal session
    its share of the CPU (autogroup), so while others are busy, two processes of ours may get
    no more than one."""
    one, two = _cores_for(1), _cores_for(2)
    print(f"  CPU share of this session now: one busy process {one:.2f} cores, two "
          f"{two:.2f} cores together: 2 workers can gain at most {two / one:.2f}x")


def _timed(cmd: list[str]) -> float:
    load = os.getloadavg()[0]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=False)
    dt = time.monotonic() - t0
    assert proc.returncode == 0, proc.stderr[-2000:]
    last = [ln for ln in proc.stdout.splitlines() if "session(s) analysed" in ln]
    print(f"  {dt:7.1f} s  (load {load:.1f} at start)  {' '.join(cmd[3:5])} ..."
          + (f"\n           {last[0]}" if last else ""))
    return dt


def _record(seeds: range) -> list[Path]:
    from analysis.cohort.executor import executor
    from analysis.demo import record_cohort

    COHORT.mkdir(parents=True, exist_ok=True)
    want = [COHORT / f"S{s:02d}.mcap" for s in seeds]
    todo = [s for s, p in zip(seeds, want, strict=True) if not p.exists()]
    if todo:
        with executor(jobs=2) as ex:
            record_cohort(ex, todo, COHORT)
    return want


def test_demo_two_workers_against_one() -> None:
    out = BENCH / "demo"
    print("\nanalyze demo, 8 simulated subjects (record, analyse, reports, group):")
    _share()
    times = {}
    for jobs in (1, 2):
        shutil.rmtree(out, ignore_errors=True)
        times[jobs] = _timed([*ANALYZE, "demo", "--jobs", str(jobs), "--out", str(out)])
    print(f"demo: 1 worker {times[1]:.1f} s, 2 workers {times[2]:.1f} s: "
          f"{times[1] / times[2]:.2f}x (target: 2 workers <= 90 s on a slow machine)")


@pytest.fixture(scope="module")
def cohort() -> list[Path]:
    return _record(range(1, SUBJECTS + 1))


def test_group_two_workers_against_one(cohort: list[Path]) -> None:
    out = BENCH / "group24"
    print(f"\nanalyze group, {SUBJECTS} simulated subjects, demo protocol, --no-cache:")
    _share()
    times = {jobs: _timed([*ANALYZE, "group", *map(str, cohort), "--no-fit", "--no-cache",
                           "--jobs", str(jobs), "--out", str(out)]) for jobs in (1, 2)}
    ratio = times[1] / times[2]
    print(f"group of {SUBJECTS}: 1 worker {times[1]:.1f} s, 2 workers {times[2]:.1f} s: "
          f"{ratio:.2f}x (target >= {SPEEDUP_TARGET}x: "
          f"{'met' if ratio >= SPEEDUP_TARGET else 'NOT met'})")


def test_rerun_after_adding_one_subject(cohort: list[Path], tmp_path: Path) -> None:
    out, cache = BENCH / "group-cache", tmp_path / "cache"
    (extra,) = _record(range(SUBJECTS + 1, SUBJECTS + 2))
    print(f"\nanalyze group --jobs 2, {SUBJECTS} subjects with an empty cache, then "
          f"{SUBJECTS + 1}:")
    first = _timed([*ANALYZE, "group", *map(str, cohort), "--no-fit", "--jobs", "2",
                    "--cache", str(cache), "--out", str(out)])
    again = _timed([*ANALYZE, "group", *map(str, [*cohort, extra]), "--no-fit", "--jobs", "2",
                    "--cache", str(cache), "--out", str(out)])
    print(f"re-run after adding one subject: {again:.1f} s against {first:.1f} s: "
          f"{again / first:.3f} of the first run (target <= {RERUN_TARGET}: "
          f"{'met' if again / first <= RERUN_TARGET else 'NOT met'})")
