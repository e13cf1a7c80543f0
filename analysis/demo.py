"""The demo job: a simulated cohort through ``protocols/demo.toml``, each session analysed, then
the group statistics.

Each subject is recorded by ``daq run`` in its own process (the same code path a lab uses),
two at a time because the demo machine has two cores.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any


class DemoError(Exception):
    """A step of the demo failed (the message carries the failing command's error)."""


def record_subject(seed: int, out_dir: Path, protocol: str = "demo") -> Path:
    """Record simulated subject ``seed`` (id ``S{seed:02d}``) with ``daq run --fast``."""
    path = out_dir / f"S{seed:02d}.mcap"
    cmd = [sys.executable, "-m", "daq", "run", protocol, "--rig", f"sim:{seed}",
           "--subject", f"S{seed:02d}", "--fast", "--yes", "--out", str(path)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
    if proc.returncode != 0 or not path.exists():
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        raise DemoError(f"recording subject {seed} failed: {' | '.join(tail)}")
    return path


def run_demo(out: Path, subjects: int, *, echo: Callable[[str], None] = print,
             print_frame: Callable[[Any, str], None] | None = None,
             jobs: int = 2) -> dict[str, Path]:
    """Run the whole demo into ``out``; returns the report paths (per subject and group)."""
    from analysis.report.group import write_group_report
    from analysis.report.session import write_session_report
    from analysis.statistics import analyze_group
    from analysis.trials import analyze_session

    t0 = time.monotonic()
    sessions = out / "sessions"
    sessions.mkdir(parents=True, exist_ok=True)
    seeds = list(range(1, subjects + 1))
    echo(f"recording {subjects} simulated subjects (protocols/demo.toml, --fast) ...")
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        paths = list(pool.map(lambda s: record_subject(s, sessions), seeds))
    echo(f"  recorded in {time.monotonic() - t0:.0f} s")
    reports: dict[str, Path] = {}
    analyses = []
    for p in paths:
        an = analyze_session(str(p))
        rep = write_session_report(an, out / p.stem)
        analyses.append(an)
        reports[p.stem] = rep.html
        echo(f"  analysed {p.name}")
    g = analyze_group(analyses)  # each session is analysed once
    links = {s: os.path.relpath(h, out / "group") for s, h in reports.items()}
    grep = write_group_report(g, out / "group", session_links=links)
    reports["group"] = grep.html
    if print_frame is not None:
        print_frame(grep.table, f"Subjects' mean head peak vs a0, {g.n_subjects} simulated "
                                "subjects")
    echo(f"demo finished in {time.monotonic() - t0:.0f} s; reports:")
    for name, h in reports.items():
        echo(f"  {name}: {h}")
    return reports
