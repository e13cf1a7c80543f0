"""`analyze session`: one session file (the cohort commands are in ``analysis.cli.cohort``)."""

from __future__ import annotations

import contextlib
import math
import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from daq.cli_errors import (
    check_new_file,
    check_out_dir,
    fail,
    os_error_text,
    relocate,
    staged_dir,
    staged_file,
)

if TYPE_CHECKING:  # pandas is loaded by the analysis a command runs, not for --help
    import pandas as pd

    from analysis.trials import SessionAnalysis


#: What the report's figures need: a helper process imports it once its trials are done.
FIGURE_MODULES = ("analysis.report.session_figures",)


@contextlib.contextmanager
def writing(out: Path) -> Iterator[Path]:
    """A report written into a temporary folder, moved into ``out`` when complete; a write
    error (a full disk) is one line and leaves ``out`` as it was."""
    try:
        with staged_dir(out) as tmp:
            yield tmp
    except OSError as exc:
        raise fail(f"cannot write the report to {out}: {os_error_text(exc)}; nothing was "
                   "written", code=1) from None


def warn(msg: str) -> None:
    """One warning on stderr, wrapped for an 80-column terminal."""
    typer.echo(textwrap.fill(f"warning: {msg}", 80, subsequent_indent="  "), err=True)


def _fmt(col: str, v: object) -> str:
    if isinstance(v, bool):
        return "yes" if v else ""
    if isinstance(v, float):
        if not math.isfinite(v):
            return "–"
        if col == "P" or col.startswith("P "):
            return "<0.001" if v < 0.001 else f"{v:.3f}"
        if "%" in col:
            return f"{v:.1f}".replace("-0.0", "0.0") if round(v, 1) == 0 else f"{v:.1f}"
        return f"{v:#.4g}".rstrip(".")
    return str(v)


def frame_text(df: pd.DataFrame, title: str, width: int = 80) -> str:
    """A small table as plain text for an 80-column terminal (floats to 3-4 figures)."""
    cols = [str(c) for c in df.columns]
    cells = [[_fmt(c, v) for c, v in zip(cols, row, strict=True)]
             for row in df.itertuples(index=False)]
    w = [max([len(c)] + [len(r[i]) for r in cells]) for i, c in enumerate(cols)]
    line = "  ".join(c.rjust(w[i]) if i else c.ljust(w[i]) for i, c in enumerate(cols))
    rows = ["  ".join(v.rjust(w[i]) if i else v.ljust(w[i]) for i, v in enumerate(r))
            for r in cells]
    rule = "-" * min(width, len(line))
    return "\n".join([title[:width], rule, line, rule, *rows])


def print_frame(df: pd.DataFrame, title: str) -> None:
    """Print a small table, readable in an 80-column terminal."""
    typer.echo(frame_text(df, title))


def run_session(path: Path, out: Path | None, rerun: Path | None, rerun_view: bool,
                full_rate: bool = False, jobs: int | None = None) -> None:
    """Analyse one session and write its report (the body of ``analyze session``): on two
    processes (``analysis.split``) with ``jobs`` 2 or more; by default (None) when this process
    has two cores and one of them was free (no other process used it) while it started."""
    from analysis.cohort.executor import default_jobs
    from analysis.report import submit_figures
    from analysis.split import Helper, HelperError

    if jobs is not None and jobs < 1:
        raise fail(f"--jobs must be at least 1 (got {jobs})")
    out_dir = out or Path("out") / path.stem
    check_out_dir(out_dir)
    if rerun is not None:
        check_new_file(rerun, "--rerun", force=True)
    try:
        # Made before the analysis's imports, so that whether a core is free is measured over
        # them and the file's opening. The report's modules (matplotlib) are imported after
        # the analysis, here and in the helper: neither holds them while its arrays are largest.
        with Helper(enabled=(jobs or default_jobs()) > 1, preload=FIGURE_MODULES,
                    when_idle=jobs is None) as helper:
            from analysis.trials import AnalysisError, analyze_session

            try:
                an = analyze_session(str(path), helper=helper)
            except AnalysisError as exc:
                raise fail(str(exc)) from None
            submit_figures(helper, an)  # the helper renders while matplotlib loads here
            from analysis.report.session import write_session_report

            with writing(out_dir) as tmp:
                rep = write_session_report(an, tmp, helper=helper)
    except HelperError as exc:
        raise fail(str(exc), code=1) from None
    rep.html = relocate(rep.html, tmp, out_dir)
    for w in an.warnings:
        warn(w)
    s = rep.summary["trials"]
    print_frame(rep.table, f"Subject {an.subject}, protocol {an.protocol or '?'}: "
                           "head STHT peak per posture")
    typer.echo("f_peak from lock-in (* at band edge); red. = peak reduction vs a0")
    flags = ", ".join(f"{k} {v}" for k, v in sorted(s["flags"].items())) or "none"
    typer.echo(textwrap.fill(f"{s['usable']} of {s['total']} trials analysed; flags: {flags}",
                             80, subsequent_indent="  "))
    if rerun is not None or rerun_view:
        _rerun(path, an, rerun, rerun_view, full_rate)
    typer.echo(f"report: {rep.html}")


def _rerun(path: Path, an: SessionAnalysis, rerun: Path | None, view: bool,
           full_rate: bool) -> None:
    try:
        from analysis import rerun_export
    except ImportError:
        raise fail("the Rerun export is not available in this installation") from None
    from daq.session import open_session

    target = rerun or Path("out") / f"{path.stem}.rrd"
    try:
        with staged_file(target) as tmp:
            rerun_export.export_session(open_session(path), an, tmp, full_rate=full_rate)
    except OSError as exc:
        raise fail(f"cannot write {target}: {os_error_text(exc)}; nothing was written",
                   code=1) from None
    typer.echo(f"rerun recording: {target} ({target.stat().st_size / 1e6:.1f} MB"
               f"{', full rate' if full_rate else ''})")
    if view:
        try:
            rerun_export.open_viewer(target)
        except OSError as exc:
            warn(f"could not open the Rerun viewer ({exc}); open {target} with `rerun`")
            return
        typer.echo("opened in the Rerun viewer (bound to 127.0.0.1)")


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""

    @app.command("session")
    def session_cmd(
        path: Annotated[Path, typer.Argument(help="Session file (.mcap) written by `daq run`.")],
        out: Annotated[Path | None, typer.Option(
            "--out", help="Output directory [out/<name>].")] = None,
        rerun: Annotated[Path | None, typer.Option(
            "--rerun", help="Also export a Rerun .rrd.")] = None,
        rerun_view: Annotated[bool, typer.Option(
            "--rerun-view", help="Open it in the viewer.")] = False,
        full_rate: Annotated[bool, typer.Option(
            "--full-rate", help="The .rrd with every channel at the sensors' rate "
            "(tens of times larger; by default the vertical acceleration at 100 Hz).")] = False,
        jobs: Annotated[int | None, typer.Option(
            "--jobs", help="Processes: 1 for this one only, 2 for a share of the trials and "
            "figures in a second one; by default 2 when a core is free (on a machine busy "
            "with other work, 1).")] = None,
    ) -> None:
        """Analyse one session: STHT per trial and posture, report in DIR."""
        run_session(path, out, rerun, rerun_view, full_rate, jobs)
