"""`analyze` commands over many sessions: ``group`` (cohort statistics, in parallel and
cached) and ``demo`` (a simulated cohort recorded and analysed on the same executor).

Only typer and the standard library are imported at start; the analysis stack (numpy, pandas,
scipy, pyarrow, Dask) is imported inside the commands.
"""

from __future__ import annotations

import sys
import textwrap
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from daq.cli_errors import check_out_dir, fail, os_error_text, relocate

JOBS_HELP = "Worker processes on this machine [all cores]; 1: analyse in this process."
SCHEDULER_HELP = ("Run the per-session tasks on a Dask cluster (tcp://HOST:8786) instead: the "
                  "session files must be on a filesystem every worker sees at the same path.")
CACHE_HELP = "Per-session result cache [beside the output: OUT/../.analysis-cache]."


def cache_dir(out: Path, cache: Path | None, no_cache: bool) -> Path | None:
    """The cache folder of ``--cache`` / ``--no-cache`` (None: no cache)."""
    if no_cache:
        return None
    return cache if cache is not None else out.parent / ".analysis-cache"


class SessionProgress:
    """A progress bar over sessions (with the trials counted so far) on a terminal's stderr;
    nothing when stderr is not a terminal."""

    def __init__(self, total: int, label: str) -> None:
        self.total, self.label, self.trials = total, label, 0
        self._bar: Any = None
        if sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

            self._bar = Progress(TextColumn("{task.description}"), BarColumn(),
                                 MofNCompleteColumn(), TextColumn("sessions"),
                                 console=Console(stderr=True), transient=True)
            self._task = self._bar.add_task(label, total=total)
            self._bar.start()

    def __call__(self, path: str, an: Any, cached: bool) -> None:
        self.trials += len(an.trials)
        if self._bar is not None:
            self._bar.update(self._task, advance=1,
                             description=f"{self.label} ({self.trials} trials)")

    def close(self) -> None:
        """Remove the bar."""
        if self._bar is not None:
            self._bar.stop()


def run_summary(run: Any, jobs_text: str, cache: Any) -> str:
    """One line: what was analysed, what came from the cache, on what, and the memory."""
    parts = [f"{run.computed} session(s) analysed, {run.cached} from the cache"]
    if run.corrupt:
        parts.append(f"{run.corrupt} corrupt cache entr{'y' if run.corrupt == 1 else 'ies'} "
                     "recomputed")
    if run.computed:
        parts.append(f"{'peak' if run.inline else 'worker peak'} memory "
                     f"{run.worker_peak_rss / 2**20:.0f} MiB")
    where = "in this process" if run.inline else jobs_text
    text = ", ".join(parts) + f"; {where}; {run.seconds:.1f} s"
    if cache.root is not None:
        text += f"; cache {cache.root} ({cache.size_bytes() / 1e6:.1f} MB)"
    return text


def run_group(paths: list[Path], out: Path, fit: bool, jobs: int | None, scheduler: str | None,
              cache: Path | None) -> None:
    """The body of ``analyze group``."""
    from analysis.cli.session import print_frame, warn, writing
    from analysis.cohort.cache import SessionCache
    from analysis.cohort.dataset import write_trials_dataset
    from analysis.cohort.executor import (
        ExecutorError,
        available_memory_bytes,
        default_jobs,
        executor,
        fit_jobs,
        worker_memory_bytes,
    )
    from analysis.cohort.run import analyze_sessions
    from analysis.report.group import write_group_report
    from analysis.statistics import GroupError, analyze_group
    from analysis.trials import AnalysisError

    seen: dict[Path, Path] = {}
    for p in paths:
        if p.resolve() in seen:
            raise fail(f"{p} is given twice (as {seen[p.resolve()]}); give each session "
                       "file once")
        seen[p.resolve()] = p
    if len(paths) < 2:  # said before the analysis, not after it
        raise fail("paired statistics need at least two subjects: give the session files of "
                   "two or more (`analyze session FILE` analyses one session)")
    check_out_dir(out)
    n_jobs = jobs or default_jobs()
    if not scheduler:  # bound the local workers' memory by what the machine has
        largest = max((p.stat().st_size for p in paths if p.is_file()), default=0)
        n_jobs, why = fit_jobs(n_jobs, worker_memory_bytes(largest), available_memory_bytes())
        if why:
            warn(why)
    store = SessionCache(cache)
    progress = SessionProgress(len(paths), "analysing")
    t0 = time.monotonic()
    try:
        with executor(n_jobs, scheduler) as ex:
            run = analyze_sessions([str(p) for p in paths], ex, store, progress)
        g = analyze_group(run.analyses, fit_model=fit)
    except (AnalysisError, GroupError, ExecutorError) as exc:
        raise fail(str(exc)) from None
    finally:
        progress.close()
    with writing(out) as tmp:
        rep = write_group_report(g, tmp)
    rep.html = relocate(rep.html, tmp, out)
    try:
        dataset = write_trials_dataset(run.analyses, out / "trials")
    except OSError as exc:
        raise fail(f"cannot write the trials dataset to {out / 'trials'}: "
                   f"{os_error_text(exc)}", code=1) from None
    for w in [*run.warnings, *g.warnings]:
        warn(w)
    print_frame(rep.table, f"Head STHT peak vs a0 across {g.n_subjects} subjects "
                           f"(protocol {g.protocol or '?'})")
    typer.echo("mean peak, red. = the mean of the subjects' peaks and of their reductions vs "
               "a0, with 95 % CI; P: Wilcoxon, paired t")
    on = f"Dask cluster {scheduler}" if scheduler else f"{n_jobs} worker(s)"
    typer.echo(textwrap.fill(run_summary(run, on, store) + f"; total {time.monotonic() - t0:.1f} s",
                             80, subsequent_indent="  "))
    typer.echo(f"trials of every session (Parquet, by subject): {dataset}")
    typer.echo(f"report: {rep.html}")


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""

    @app.command("group")
    def group_cmd(
        paths: Annotated[list[Path], typer.Argument(
            help="Session files, one or more per subject.")],
        out: Annotated[Path, typer.Option("--out", help="Output directory.")] = Path("out/group"),
        fit: Annotated[bool, typer.Option(
            "--fit/--no-fit", help="Fit the model to the cohort.")] = True,
        jobs: Annotated[int | None, typer.Option("--jobs", "-j", min=1, help=JOBS_HELP)] = None,
        scheduler: Annotated[str | None, typer.Option(
            "--scheduler", help=SCHEDULER_HELP)] = None,
        cache: Annotated[Path | None, typer.Option("--cache", help=CACHE_HELP)] = None,
        no_cache: Annotated[bool, typer.Option(
            "--no-cache", help="Analyse every session anew.")] = False,
    ) -> None:
        """Cohort statistics over sessions: paired tests vs a0, correlations, model comparison;
        every trial in one Parquet dataset (OUT/trials)."""
        run_group(paths, out, fit, jobs, scheduler, cache_dir(out, cache, no_cache))

    @app.command("demo")
    def demo_cmd(
        out: Annotated[Path, typer.Option("--out", help="Output directory.")] = Path("out/demo"),
        subjects: Annotated[int, typer.Option("--subjects", min=2, help="Simulated subjects.")] = 8,
        jobs: Annotated[int | None, typer.Option("--jobs", "-j", min=1, help=JOBS_HELP)] = None,
    ) -> None:
        """Simulate a cohort through protocols/demo.toml, analyse each session and the group;
        recording and analysis run on the same workers."""
        from analysis.cli.session import print_frame
        from analysis.demo import DemoError, run_demo

        try:
            run_demo(out, subjects, echo=typer.echo, print_frame=print_frame, jobs=jobs,
                     cache=cache_dir(out, None, False))
        except DemoError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None
