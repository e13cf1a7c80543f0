"""`analyze` commands: ``session`` (one session file), ``group`` (a cohort) and ``demo``."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import typer
from rich.console import Console
from rich.table import Table

console = Console()


def _fail(msg: str) -> typer.Exit:
    typer.echo(f"error: {msg}", err=True)
    return typer.Exit(2)


def print_frame(df: pd.DataFrame, title: str) -> None:
    """Print a small table (floats to 3 decimals)."""
    t = Table(title=title)
    for c in df.columns:
        t.add_column(str(c), justify="right")
    for row in df.itertuples(index=False):
        t.add_row(*[f"{v:.3f}" if isinstance(v, float) else str(v) for v in row])
    console.print(t)


def run_session(path: Path, out: Path | None, rerun: Path | None, rerun_view: bool) -> None:
    """Analyse one session and write its report (the body of ``analyze session``)."""
    from analysis.session_report import write_session_report
    from analysis.trials import AnalysisError, analyze_session

    try:
        an = analyze_session(str(path))
    except AnalysisError as exc:
        raise _fail(str(exc)) from None
    out_dir = out or Path("out") / path.stem
    rep = write_session_report(an, out_dir)
    for w in an.warnings:
        typer.echo(f"warning: {w}", err=True)
    print_frame(rep.table, f"Head STHT peaks, subject {an.subject}")
    s = rep.summary["trials"]
    typer.echo(f"{s['usable']} usable of {s['total']} trials; flags: {s['flags'] or 'none'}")
    if rerun is not None or rerun_view:
        _rerun(path, an, rerun, rerun_view)
    typer.echo(f"report: {rep.html}")


def _rerun(path: Path, an: object, rerun: Path | None, view: bool) -> None:
    import importlib

    try:
        rerun_export = importlib.import_module("analysis.rerun_export")
    except ImportError:
        raise _fail("the Rerun export is not available in this installation") from None
    from daq.session import open_session

    target = rerun or Path("out") / f"{path.stem}.rrd"
    rerun_export.export_session(open_session(path), an, target)
    typer.echo(f"rerun recording: {target}")
    if view:
        import subprocess
        import sys

        subprocess.Popen([sys.executable, "-m", "rerun", str(target)])


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""

    @app.command("session")
    def session_cmd(
        path: Path = typer.Argument(..., help="Session file (.mcap) written by `daq run`."),
        out: Path | None = typer.Option(None, "--out", help="Output directory [out/<name>]."),
        rerun: Path | None = typer.Option(None, "--rerun", help="Also export a Rerun .rrd."),
        rerun_view: bool = typer.Option(False, "--rerun-view", help="Open it in the viewer."),
    ) -> None:
        """Analyse one session: STHT per trial and posture, report in DIR."""
        run_session(path, out, rerun, rerun_view)

    @app.command("group")
    def group_cmd(
        paths: list[Path] = typer.Argument(..., help="Session files, one or more per subject."),
        out: Path = typer.Option(Path("out/group"), "--out", help="Output directory."),
        fit: bool = typer.Option(True, "--fit/--no-fit", help="Fit the model to the cohort."),
    ) -> None:
        """Cohort statistics over sessions: paired tests vs a0, correlations, model comparison."""
        from analysis.group import GroupError, analyze_group, write_group_report

        try:
            g = analyze_group([str(p) for p in paths], fit_model=fit)
        except GroupError as exc:
            raise _fail(str(exc)) from None
        rep = write_group_report(g, out)
        print_frame(rep.table, f"Head peak vs a0 across {g.n_subjects} subjects")
        typer.echo(f"report: {rep.html}")

    @app.command("demo")
    def demo_cmd(
        out: Path = typer.Option(Path("out/demo"), "--out", help="Output directory."),
        subjects: int = typer.Option(8, "--subjects", min=2, help="Simulated subjects."),
    ) -> None:
        """Simulate a cohort through protocols/demo.toml, analyse each session and the group."""
        from analysis.demo import DemoError, run_demo

        try:
            run_demo(out, subjects, echo=typer.echo, print_frame=print_frame)
        except DemoError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None
