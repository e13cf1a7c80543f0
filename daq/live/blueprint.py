"""Entity paths, the one table of colours and names, and the live dashboard's blueprint.

Laid out to be read at a glance from across the lab, on a lab laptop (1280 × 800) as on a
1920 × 1080 screen. Left: the trial card (what to do now, how long, how far into the session)
and the vertical acceleration, head sensors in one plot and seat and plate in the other.
Right: the head STHT against frequency for the running posture, the STHT of the hold so far
against the model, exposure, sensor health and the event log.

Every placement has one colour, in every panel of the live dashboard and of the after-the-fact
export (``analysis.rerun_export``): ``COLORS``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from daq.events import WARN_KINDS, EventKind, Outcome
from daq.stream import HEAD_PLACEMENTS, PLACEMENTS, Event

#: Timeline of every live entity: session-clock time as a duration.
TIMELINE = "time"

ACCEL = "/accel"  #: ``/accel/<placement>``: vertical acceleration, m/s^2 (decimated)
TRIAL = "/trial/current"  #: markdown document of the current trial (the trial card)
PHASE = "/trial/phase"  #: StateChange lane of the trial phases
#: ``/stht/live/<head|forehead|backhead|model>``: |STHT| of the hold so far
STHT_LIVE = "/stht/live"
STHT_TRIAL = "/stht/trial"  #: ``/stht/trial/<head|forehead|backhead>``: final |STHT| of each hold
#: ``/stht/curve/<posture>/<head|forehead|backhead|model>``: |STHT| against frequency so far
CURVES = "/stht/curve"
#: the running posture's curve, drawn in the dashboard: ``RUNNING/<location|model|live|...>``
RUNNING = f"{CURVES}/running"
HEALTH = "/health"  #: ``/health/<placement>/<metric>`` scalars and ``/health/summary``
EXPOSURE = "/exposure"  #: ``/exposure/<series>`` scalars from exposure events
EVENTS = "/events"  #: TextLog of every event

#: Sensors whose signal divided by the seat's is a seat-to-head transmissibility.
#: STHT locations: the study's head (mean of the two sensors' STHT) and each head sensor.
LOCATIONS: tuple[str, ...] = ("head", *HEAD_PLACEMENTS)

Rgb = tuple[int, int, int]

#: One colour per placement, everywhere (Okabe–Ito palette: tells apart with colour blindness).
#: the plot box in scene units (the view's y axis points down; the transform flips it)
BOX_W, BOX_H = 100.0, 50.0
#: what the view shows, scene units: the box with room for the tick labels below and left,
#: the title above and the legend on the right (panels are wider than tall at both sizes)
PLOT_BOUNDS: dict[str, tuple[float, float]] = {"x_range": (-11.0, 133.0),
                                               "y_range": (-7.0, 62.0)}

COLORS: dict[str, Rgb] = {
    "head": (230, 159, 0),  # orange: the study's head STHT, the number that matters
    "forehead": (86, 180, 233),  # sky blue
    "backhead": (204, 121, 167),  # reddish purple
    "seat": (0, 158, 115),  # bluish green
    "plate": (0, 114, 178),  # blue
    "model": (200, 200, 200),  # light grey: the 4-DOF model
    "action": (240, 228, 66),  # yellow: the EU exposure action value
    "limit": (213, 94, 0),  # vermillion: the exposure limit
    "axes": (110, 110, 110),  # plot frames and grid lines drawn by us
}

#: How people call each placement and location (never an entity path).
NAMES: dict[str, str] = {
    "head": "head (mean)",
    "forehead": "forehead",
    "backhead": "back of head",
    "seat": "seat",
    "plate": "plate",
    "model": "model",
}

#: exposure event key -> (series path under EXPOSURE, name, colour key)
EXPOSURE_SERIES: dict[str, tuple[str, str, str]] = {
    "vdv_total_m_s175": ("vdv", "VDV so far", "seat"),
    "action_value_m_s175": ("action", "action value", "action"),
    "limit_value_m_s175": ("limit", "limit", "limit"),
}

#: Event kinds shown as warnings in the event log (besides aborted and invalid outcomes).


def trial_label(posture: str | None, frequency_hz: float | None, repeat: int | None) -> str:
    """``a0 2 Hz #1``: how the event log and the trial lanes name a trial."""
    f = "?" if frequency_hz is None else format(frequency_hz, "g")
    return f"{posture or '?'} {f} Hz #{'?' if repeat is None else repeat}"


def clock_text(t_s: float) -> str:
    """``1:02:03`` or ``02:03``: a session time, s, as the event log prints it."""
    m, s = divmod(int(max(0.0, t_s)), 60)
    return f"{m // 60}:{m % 60:02d}:{s:02d}" if m >= 60 else f"{m:02d}:{s:02d}"


def event_line(ev: Event, t_s: float | None = None) -> tuple[str, bool] | None:
    """The event log's line for ``ev`` (starting with its session time ``t_s``, s, when
    given: the log's own time column is cut short in a narrow panel) and whether it is a
    warning; None for an exposure reading (about once a second during holds: plotted under
    EXPOSURE, not logged)."""
    if ev.kind == EventKind.EXPOSURE:
        return None
    words = [] if t_s is None else [clock_text(t_s)]
    words.append(ev.kind)
    if ev.trial_id:
        words.append(trial_label(ev.posture, ev.frequency_hz, ev.repeat))
    if ev.outcome:
        words.append(ev.outcome)
    if ev.message:
        words.append(f"— {ev.message}")
    warn = ev.kind in WARN_KINDS or ev.outcome in (Outcome.ABORTED, Outcome.INVALID)
    return " ".join(words), warn


def exposure_values(ev: Event) -> dict[str, float]:
    """series path -> value of the plotted numbers of an ``exposure`` event (not, say, its
    ``attempt`` counter)."""
    out: dict[str, float] = {}
    for key, (series, _, _) in EXPOSURE_SERIES.items():
        value = (ev.extra or {}).get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            out[f"{EXPOSURE}/{series}"] = float(value)
    return out


def accel_path(placement: str) -> str:
    """Entity path of a sensor's live vertical acceleration."""
    return f"{ACCEL}/{placement}"


def curve_path(posture: str) -> str:
    """Entity path (origin) of one posture's STHT curve."""
    return f"{CURVES}/{posture}"


def scrolling(window_s: float, ahead_s: float = 0.0) -> rrb.VisibleTimeRange:
    """The ``window_s`` seconds up to the time cursor (and ``ahead_s`` past it)."""
    return rrb.VisibleTimeRange(
        TIMELINE,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-float(window_s)),
        end=rrb.TimeRangeBoundary.cursor_relative(seconds=float(ahead_s)),
    )


def legend() -> rrb.PlotLegend:
    """A small legend in the top left corner, out of the way of the newest data."""
    return rrb.PlotLegend(corner=rrb.Corner2D.LeftTop, visible=True)


#: the two acceleration plots: group key -> (title, placements)
ACCEL_GROUPS: dict[str, tuple[str, tuple[str, ...]]] = {
    "head": ("Head: vertical acceleration (m/s²)", HEAD_PLACEMENTS),
    "base": ("Seat and plate: vertical acceleration (m/s²)", ("seat", "plate")),
}
#: half-ranges of the acceleration plots, m/s²: each shows at least two numbered ticks in a
#: 190-pixel plot (a 1280 × 800 screen); ±0.5 to ±0.9 would number only the zero
_ACCEL_RANGES = (0.15, 0.25, 0.4, 1.2, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 20.0, 40.0)


def accel_range(peak_m_s2: float) -> float:
    """The half-range of an acceleration plot that holds ``peak_m_s2`` with room to spare."""
    want = 1.3 * abs(peak_m_s2)
    return next((r for r in _ACCEL_RANGES if r >= want), _ACCEL_RANGES[-1])


def accel_views(origin: str, window_s: float,
                ranges: dict[str, float] | None = None) -> list[rrb.View]:
    """The two acceleration plots: head sensors together, seat and plate together.

    Two plots rather than four: each is tall enough for its axis numbers at 1280 × 800, and
    the head's amplitude stands beside the seat's. ``ranges`` (group key -> half-range,
    m/s²) fixes the vertical axes, which the viewer's own fitting let the sine run off while
    the amplitude changed; without it they fit the data.
    """
    views: list[rrb.View] = []
    for key, (name, places) in ACCEL_GROUPS.items():
        r = (ranges or {}).get(key)
        views.append(rrb.TimeSeriesView(
            origin=origin, contents=[f"{origin}/{p}" for p in places], name=name,
            time_ranges=scrolling(window_s), plot_legend=legend(),
            axis_x=rrb.TimeAxis(view_range=rr.TimeRange(
                start=rrb.TimeRangeBoundary.cursor_relative(seconds=-float(window_s)),
                end=rrb.TimeRangeBoundary.cursor_relative())),
            axis_y=None if r is None else rrb.ScalarAxis(range=(-r, r))))
    return views


def curve_view(plot: str, name: str) -> rrb.Spatial2DView:
    """STHT against frequency (``daq.live.curves.CurvePlot`` at ``plot``), drawn in a 2D view:
    points and lines that follow the time cursor, which a bar chart or a time series cannot
    do over a frequency axis. The view's origin is the plot's parent, so that the plot's own
    transform (data units to the plot box) applies."""

    parent = plot.rsplit("/", 1)[0] or "/"
    return rrb.Spatial2DView(origin=parent, contents=[f"{plot}/**"], name=name,
                             visual_bounds=rrb.VisualBounds2D(**PLOT_BOUNDS))


def event_log(origin: str = EVENTS) -> rrb.TextLogView:
    """The event log: level and text, which starts with the session time (no entity path
    column, no timeline column: a narrow panel cut it to ``+6…``)."""
    return rrb.TextLogView(
        origin=origin, name="Event log",
        columns=rrb.TextLogColumns(
            timeline_columns=[rrb.encodings.TimelineColumn(TIMELINE, visible=False)],
            text_log_columns=[rrb.encodings.TextLogColumn("LogLevel"),
                              rrb.encodings.TextLogColumn("Body"),
                              rrb.encodings.TextLogColumn("EntityPath", visible=False)]),
    )


def so_far(origin: str, name: str, **kwargs: Any) -> rrb.TimeSeriesView:
    """A time series from the session's start up to the time cursor (queried and shown)."""
    start, end = rrb.TimeRangeBoundary.infinite(), rrb.TimeRangeBoundary.cursor_relative()
    return rrb.TimeSeriesView(
        origin=origin, name=name, plot_legend=legend(),
        time_ranges=rrb.VisibleTimeRange(TIMELINE, start=start, end=end),
        axis_x=rrb.TimeAxis(view_range=rr.TimeRange(start=start, end=end)), **kwargs)


def exposure_view() -> rrb.TimeSeriesView:
    """Cumulative VDV against the action value and the limit, from the session's start."""
    return so_far(EXPOSURE, "Exposure: VDV (m/s^1.75)")


def live_blueprint(postures: Sequence[str] = (), *, window_s: float = 8.0,
                   hold_window_s: float = 60.0,
                   accel_ranges: dict[str, float] | None = None) -> rrb.Blueprint:
    """The dashboard layout; ``window_s`` is the scrolling width of the acceleration plots, s,
    ``hold_window_s`` that of the STHT-of-the-hold plot, s; ``accel_ranges`` the half-ranges
    of the acceleration plots (see ``accel_views``). ``postures`` is kept for callers that
    name them; the curve view always shows the running posture."""
    del postures
    left = rrb.Vertical(
        rrb.TextDocumentView(origin=TRIAL, name="Trial"),
        *accel_views(ACCEL, window_s, accel_ranges),
        row_shares=[0.9, 1.0, 1.0],
    )
    right = rrb.Vertical(
        curve_view(RUNNING, "STHT vs frequency: running posture"),
        rrb.TimeSeriesView(origin=STHT_LIVE, name="STHT of this hold vs model",
                           time_ranges=scrolling(hold_window_s), plot_legend=legend()),
        rrb.Horizontal(exposure_view(),
                       rrb.TextDocumentView(origin=f"{HEALTH}/summary", name="Sensors"),
                       column_shares=[1.0, 1.0]),
        event_log(),
        row_shares=[1.3, 0.85, 1.0, 0.7],
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[1.0, 1.0]),
        rrb.TimePanel(timeline=TIMELINE, play_state="following", state="collapsed"),
        collapse_panels=True,
    )


def series_styles(log: Callable[..., None]) -> None:
    """Name and colour every plotted series once (static), as the live dashboard and the
    after-the-fact export both show them."""
    for p in PLACEMENTS:
        log(accel_path(p), rr.SeriesLines(names=NAMES[p], colors=COLORS[p]), static=True)
    for loc in LOCATIONS:
        log(f"{STHT_LIVE}/{loc}", rr.SeriesLines(names=NAMES[loc], colors=COLORS[loc],
                                                    widths=4.0 if loc == "head" else 1.5),
            static=True)
    # the model as dots: a line would hide the head's, which is often right on it
    log(f"{STHT_LIVE}/model", rr.SeriesPoints(names=NAMES["model"], colors=COLORS["model"],
                                                 marker_sizes=2.5), static=True)
    for series, name, color in EXPOSURE_SERIES.values():
        log(f"{EXPOSURE}/{series}", rr.SeriesLines(names=name, colors=COLORS[color],
                                                      widths=2.0), static=True)


__all__ = ["ACCEL", "COLORS", "CURVES", "EVENTS", "EXPOSURE", "EXPOSURE_SERIES",
           "HEALTH", "LOCATIONS", "NAMES", "PHASE", "PLACEMENTS", "RUNNING", "STHT_LIVE",
           "STHT_TRIAL", "TIMELINE", "TRIAL", "WARN_KINDS", "accel_path", "curve_path",
           "event_line", "exposure_values", "live_blueprint", "series_styles", "trial_label"]
