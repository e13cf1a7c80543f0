"""Presentation: the session and cohort reports (numbers formatted, figures, HTML)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from analysis.split import Helper
    from analysis.trials import SessionAnalysis

#: The helper process's share of a session report's figures, as a job (``analysis.split``).
FIGURES_JOB = "rendering the figures"


def submit_figures(helper: Helper, an: SessionAnalysis) -> None:
    """Give a running helper its share of ``an``'s figures, once: sent by name, so this does
    not import matplotlib (this process can import it while the helper renders)."""
    from analysis.split import call

    if helper.running and not helper.pending(FIGURES_JOB):
        helper.submit(FIGURES_JOB, call, "analysis.report.session_figures", "helper_share", an)
