"""Entity paths and the one blueprint of the live dashboard, laid out for a lab screen.

Left: the vertical acceleration of the four sensors in a scrolling window (what the operator
watches most). Right: the current trial, the live STHT of the hold, the STHT curves so far,
sensor health, exposure and the event log.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

from daq.stream import PLACEMENTS, Event

#: Timeline of every live entity: session-clock time as a duration.
TIMELINE = "time"

ACCEL = "/accel"  #: ``/accel/<placement>``: vertical acceleration, m/s^2 (decimated)
TRIAL = "/trial/current"  #: markdown document of the current trial
PHASE = "/trial/phase"  #: StateChange lane of the trial phases
STHT_LIVE = "/stht/live"  #: ``/stht/live/<head placement>``: |STHT| of the running hold
STHT_TRIAL = "/stht/trial"  #: ``/stht/trial/<head placement>``: final |STHT| of each hold
CURVES = "/stht/curve"  #: ``/stht/curve/<posture>/<location|model>``: bar charts vs frequency
HEALTH = "/health"  #: ``/health/<placement>/<metric>`` scalars and ``/health/summary``
EXPOSURE = "/exposure"  #: ``/exposure/<key>`` scalars from exposure events
EVENTS = "/events"  #: TextLog of every event

#: Sensors whose signal divided by the seat's is a seat-to-head transmissibility.
HEAD_PLACEMENTS: tuple[str, ...] = ("forehead", "backhead")


#: Event kinds shown as warnings in the event log (besides aborted and invalid outcomes).
WARN_KINDS = frozenset({"warning", "abort", "skip", "redo", "override"})
#: The numbers of an ``exposure`` event that are plotted (not its ``attempt`` counter, say).
EXPOSURE_SERIES = ("vdv_total_m_s175", "vdv_trial", "action_value_m_s175",
                   "limit_value_m_s175")


def trial_label(posture: str | None, frequency_hz: float | None, repeat: int | None) -> str:
    """``a0 2 Hz #1``: how the event log and the trial lanes name a trial."""
    f = "?" if frequency_hz is None else format(frequency_hz, "g")
    return f"{posture or '?'} {f} Hz #{'?' if repeat is None else repeat}"


def event_line(ev: Event) -> tuple[str, bool] | None:
    """The event log's line for ``ev`` and whether it is a warning; None for an exposure
    reading (about once a second during holds: plotted under EXPOSURE, not logged)."""
    if ev.kind == "exposure":
        return None
    words = [ev.kind]
    if ev.trial_id:
        words.append(trial_label(ev.posture, ev.frequency_hz, ev.repeat))
    if ev.outcome:
        words.append(ev.outcome)
    if ev.message:
        words.append(f"— {ev.message}")
    return " ".join(words), ev.kind in WARN_KINDS or ev.outcome in ("aborted", "invalid")


def accel_path(placement: str) -> str:
    """Entity path of a sensor's live vertical acceleration."""
    return f"{ACCEL}/{placement}"


def curve_path(posture: str) -> str:
    """Entity path (origin) of one posture's STHT curve."""
    return f"{CURVES}/{posture}"


def _scrolling(window_s: float) -> rrb.VisibleTimeRange:
    return rrb.VisibleTimeRange(
        TIMELINE,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-float(window_s)),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )


def live_blueprint(postures: Sequence[str], *, window_s: float = 8.0) -> rrb.Blueprint:
    """The dashboard layout; ``window_s`` is the scrolling width of the signal plots, s."""
    accel = rrb.Vertical(
        *[
            rrb.TimeSeriesView(origin=accel_path(p), name=f"{p} vertical (m/s²)",
                               time_ranges=_scrolling(window_s))
            for p in PLACEMENTS
        ],
        name="Vertical acceleration",
    )
    curves: list[rrb.View] = [
        rrb.BarChartView(origin=curve_path(p), name=f"STHT {p}") for p in postures
    ]
    if not curves:
        curves = [rrb.BarChartView(origin=CURVES, name="STHT curves")]
    right = rrb.Vertical(
        rrb.Horizontal(
            rrb.TextDocumentView(origin=TRIAL, name="Current trial"),
            rrb.TimeSeriesView(origin=STHT_LIVE, name="Live STHT (hold)"),
            column_shares=[1.0, 1.5],
        ),
        rrb.Tabs(*curves, name="STHT curves (measured | model)"),
        rrb.Horizontal(
            rrb.TextDocumentView(origin=f"{HEALTH}/summary", name="Sensor health"),
            rrb.TimeSeriesView(origin=EXPOSURE, name="Cumulative exposure"),
        ),
        rrb.TextLogView(origin=EVENTS, name="Event log"),
        row_shares=[1.2, 1.5, 1.0, 1.0],
    )
    return rrb.Blueprint(
        rrb.Horizontal(accel, right, column_shares=[1.3, 1.0]),
        rrb.TimePanel(timeline=TIMELINE, play_state="following"),
        collapse_panels=True,
    )
