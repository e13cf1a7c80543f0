"""Benchmark: every command answers at once (issue 10, section 1).

Whole processes, as an operator types them, each ``REPEATS`` times in turn (medians), beside
two floors measured in the same run:

- the issue's floor: a Python process that imports typer and rich;
- a typer floor: the ``--help`` of a sub-command of a two-command typer app (what typer
  itself costs to parse a sub-command, whatever the app imports), for context.

Target and assertion: each ``--help`` <= 2x the issue's floor. (Typer is pinned below 0.29:
0.29 builds a pydantic adapter for every parameter when it parses any sub-command, which
alone put every sub-command's ``--help`` at ~3x the floor.)
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

REPEATS = 7
TARGET = 2.0
ROOT = Path(__file__).resolve().parents[2]

_TYPER_APP = """
import typer
app = typer.Typer(add_completion=False, rich_markup_mode=None)
@app.command()
def one(path: str = typer.Argument(...)) -> None:
    pass
@app.command()
def two() -> None:
    pass
app()
"""

COMMANDS: dict[str, list[str]] = {
    "floor: import typer, rich": ["-c", "import typer, rich"],
    "typer floor: APP one --help": ["-c", _TYPER_APP, "one", "--help"],
    "daq --help": ["-m", "daq", "--help"],
    "daq info --help": ["-m", "daq", "info", "--help"],
    "daq run --help": ["-m", "daq", "run", "--help"],
    "analyze --help": ["-m", "analysis", "--help"],
    "analyze session --help": ["-m", "analysis", "session", "--help"],
}


def test_help_of_every_command_vs_the_import_floor() -> None:
    times: dict[str, list[float]] = {k: [] for k in COMMANDS}
    for _ in range(REPEATS):
        for name, args in COMMANDS.items():
            t = time.perf_counter()
            subprocess.run([sys.executable, *args], check=True, stdout=subprocess.DEVNULL,
                           cwd=ROOT)
            times[name].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in times.items()}
    floor, typer_floor = med["floor: import typer, rich"], med["typer floor: APP one --help"]
    print(f"\ncommand start-up, whole process (medians of {REPEATS}, interleaved, shared "
          "machine):")
    for name, m in med.items():
        print(f"  {name:<28} {m:5.2f} s  {m / floor:4.1f}x the floor  "
              f"{m / typer_floor:4.1f}x the typer floor")
    print(f"  target: each --help <= {TARGET:g}x the floor")
    for name, m in med.items():
        if "--help" in name and not name.startswith("typer"):
            assert m <= TARGET * floor, name
