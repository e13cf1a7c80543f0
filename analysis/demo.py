"""The demo job: a simulated cohort through ``protocols/demo.toml``, each session analysed and
reported, then the group statistics.

Each subject is recorded by ``daq run`` in its own process (the same code path a lab uses).
Recording, analysis and the per-session reports are tasks on one executor (all cores by
default), the analysis through the same per-session task and cache as ``analyze group``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import BrokenExecutor, Executor
from pathlib import Path
from typing import Any


class DemoError(Exception):
    """A step of the demo failed (the message carries the failing command's error)."""


def record_subject(seed: int, out_dir: Path, protocol: str = "demo") -> Path:
    """Record simulated subject ``seed`` (id ``S{seed:02d}``) with ``daq run --fast``."""
    path = out_dir / f"S{seed:02d}.mcap"
    cmd = [sys.executable, "-m", "daq", "run", protocol, "--rig", f"sim:{seed}",
           "--subject", f"S{seed:02d}", "--fast", "--yes", "--force", "--out", str(path)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
    if proc.returncode != 0 or not path.exists():
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        raise DemoError(f"recording subject {seed} failed: {' | '.join(tail)}")
    return path


def report_task(an: Any, out_dir: Path) -> Path:
    """Write one session's report; returns its page."""
    from analysis.report.session import write_session_report

    return Path(write_session_report(an, out_dir).html)


def record_cohort(ex: Executor, seeds: list[int], out_dir: Path) -> list[Path]:
    """Record the subjects ``seeds`` on ``ex``; session files in seed order."""
    futures = [ex.submit(record_subject, s, out_dir) for s in seeds]
    try:
        return [f.result() for f in futures]
    finally:
        for f in futures:
            f.cancel()


def run_demo(out: Path, subjects: int, *, echo: Callable[[str], None] = print,
             print_frame: Callable[[Any, str], None] | None = None,
             jobs: int | None = None, cache: Path | None = None) -> dict[str, Path]:
    """Run the whole demo into ``out`` on ``jobs`` workers (all cores when None); returns the
    report pages (per subject and the group's)."""
    from analysis.cohort.cache import SessionCache
    from analysis.cohort.dataset import write_trials_dataset
    from analysis.cohort.executor import ExecutorError, default_jobs, executor
    from analysis.cohort.run import analyze_sessions
    from analysis.report.group import write_group_report
    from analysis.statistics import analyze_group
    from analysis.trials import AnalysisError

    t0 = time.monotonic()
    n_jobs = jobs or default_jobs()
    sessions = out / "sessions"
    sessions.mkdir(parents=True, exist_ok=True)
    seeds = list(range(1, subjects + 1))
    reports: dict[str, Path] = {}
    try:
        with executor(n_jobs) as ex:
            echo(f"recording {subjects} simulated subjects (protocols/demo.toml, --fast) on "
                 f"{n_jobs} worker(s) ...")
            paths = record_cohort(ex, seeds, sessions)
            echo(f"  recorded in {time.monotonic() - t0:.0f} s")
            run = analyze_sessions([str(p) for p in paths], ex, SessionCache(cache),
                                   lambda p, an, c: echo(f"  analysed {Path(p).name}"))
            pages = [ex.submit(report_task, an, out / Path(p).stem)
                     for p, an in zip(paths, run.analyses, strict=True)]
            for p, page in zip(paths, pages, strict=True):
                reports[p.stem] = page.result()
    except (AnalysisError, ExecutorError) as exc:
        raise DemoError(str(exc)) from None
    except BrokenExecutor:
        raise DemoError("a worker process died (out of memory? try --jobs 1)") from None
    g = analyze_group(run.analyses)  # each session is analysed once
    links = {s: os.path.relpath(h, out / "group") for s, h in reports.items()}
    grep = write_group_report(g, out / "group", session_links=links)
    write_trials_dataset(run.analyses, out / "group" / "trials")
    reports["group"] = grep.html
    if print_frame is not None:
        print_frame(grep.table, f"Subjects' mean head peak vs a0, {g.n_subjects} simulated "
                                "subjects")
    echo(f"demo finished in {time.monotonic() - t0:.0f} s on {n_jobs} worker(s) (worker peak "
         f"memory {run.worker_peak_rss / 2**20:.0f} MiB); reports:")
    for name, h in reports.items():
        echo(f"  {name}: {h}")
    echo(f"  trials of every session (Parquet, by subject): {out / 'group' / 'trials'}")
    return reports
