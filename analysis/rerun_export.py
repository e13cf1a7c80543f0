"""A whole session as a Rerun recording for browsing (``analyze SESSION.mcap --rerun FILE.rrd``).

On the ``time`` timeline (session clock, as in the live dashboard): the vertical acceleration
of each sensor decimated to about 100 Hz, as the live viewers get it (``--full-rate`` adds
every channel at the sensors' full rate), trials as a lane of annotated ranges, events as a
log, exposure, the per-trial estimates at the end of each hold, and the STHT curves of the
posture at the time cursor (each location as points, the model as a line) as they stood at
that moment of the session. Colours, names and panels are the live dashboard's
(``daq.live.blueprint``).

Decimated by default because the full-rate file of a 9-minute demo session was 208 MB, which a
browser had not finished loading after 7 minutes; decimated it is 7 MB.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray

from analysis.trials import SessionAnalysis
from daq.dsp.signals import G_M_S2
from daq.live import blueprint as bp
from daq.live.blueprint import series_styles
from daq.live.curves import CurvePlot
from daq.session import Session

TIMELINE = "time"
#: columns of one plotted group of a sensor, and their unit
GROUPS: dict[str, tuple[tuple[str, ...], str]] = {
    "acc": (("ax", "ay", "az"), "g"),
    "gyro": (("wx", "wy", "wz"), "deg/s"),
    "angle": (("roll", "pitch", "yaw"), "deg"),
    "temp": (("temp_c",), "degC"),
}
CURVE_COLUMNS = ("posture", "frequency_hz", "estimator", "location", "stht_mean", "stht_sd", "n")
#: the estimators whose curves are drawn: the better one first, then the study's own
CURVE_ESTIMATORS: dict[str, str] = {"lockin": "lock-in", "peak_ratio": "study: ratio of maxima"}
#: per-trial estimates: the colour is the location's, the marker the estimator's
_SHAPE = rr.components.MarkerShape
_MARKERS = {"lockin": _SHAPE.Circle, "peak_ratio": _SHAPE.Cross, "h1": _SHAPE.Diamond,
            "rms_ratio": _SHAPE.Square}
#: rate of the decimated vertical acceleration, Hz (the live viewers'; a 5 Hz drive keeps 20
#: samples a cycle); half the file that 200 Hz made
DECIMATED_HZ = 100.0
#: samples per send_columns call: bounds memory on a 3-hour session
_PIECE = 16_000


@dataclass(frozen=True)
class TrialEstimate:
    """Per-trial estimates: ``stht`` maps "estimator/location" to |STHT|."""

    trial_id: str
    posture: str
    frequency_hz: float
    repeat: int
    status: str
    stht: Mapping[str, float] = field(default_factory=dict)
    flags: tuple[str, ...] = ()
    usable: bool | None = None  #: counts in the curves; None: when completed


@dataclass(frozen=True)
class ExportResults:
    """What the export needs from the session analysis.

    ``curves`` has the columns of ``CURVE_COLUMNS``; ``model`` maps posture to
    (frequencies_hz, |STHT|) of the model curve.
    """

    trials: list[TrialEstimate]
    curves: pd.DataFrame
    model: Mapping[str, tuple[Any, Any]] = field(default_factory=dict)

    @classmethod
    def from_analysis(cls, an: SessionAnalysis | ExportResults,
                      model: Mapping[str, tuple[Any, Any]] | None = None) -> ExportResults:
        """Adapt a session analysis, or pass an ``ExportResults`` through."""
        if isinstance(an, ExportResults):
            return an if model is None else cls(an.trials, an.curves, model)
        trials = [
            TrialEstimate(
                trial_id=str(r.trial_id), posture=str(r.posture),
                frequency_hz=float(r.frequency_hz), repeat=int(r.repeat), status=str(r.status),
                stht=dict(r.stht), flags=tuple(r.flags), usable=r.usable,
            )
            for r in an.trials
        ]
        curves = pd.DataFrame(an.curves())
        return cls(trials, curves, dict(model) if model is not None else _default_model(an, curves))


def _default_model(an: SessionAnalysis, curves: pd.DataFrame) -> dict[str, tuple[Any, Any]]:
    """The simulated subject's true model curves if known, else the nominal ones; {} if none."""
    if curves.empty:
        return {}
    try:
        from analysis.model_curves import model_curves

        f = curves["frequency_hz"].astype(float)
        mc = model_curves(an, float(f.min()) * 0.8, float(f.max()) * 1.2)
    except Exception:  # the model is a nicety here; the export goes on without it
        return {}
    label = "model (subject, true)" if "model (subject, true)" in mc.curves else "model (nominal)"
    return {p: (mc.freqs_hz, mag) for p, mag in mc.curves.get(label, {}).items()}


@dataclass(frozen=True)
class ExportSummary:
    """What was written."""

    path: Path
    placements: tuple[str, ...]
    samples: int
    trials: int
    estimates: int
    curves: int

    def to_pandas(self) -> pd.DataFrame:
        """One-row table of the summary."""
        return pd.DataFrame([{
            "path": str(self.path), "placements": ",".join(self.placements),
            "samples": self.samples, "trials": self.trials, "estimates": self.estimates,
            "curves": self.curves,
        }])


# Times on the timeline count from the session's first message: a real run's clock reads the
# host's time since boot, which means nothing to someone browsing the session.

def _duration(t_ns: NDArray[np.int64], t0_ns: int) -> rr.TimeColumn:
    return rr.TimeColumn(TIMELINE, duration=(t_ns - t0_ns).astype("timedelta64[ns]"))


def _at(rec: rr.RecordingStream, t_ns: int, t0_ns: int) -> None:
    rec.set_time(TIMELINE, duration=np.timedelta64(int(t_ns) - t0_ns, "ns"))


def _vertical(acc: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Vertical acceleration, m/s^2, of accelerations in g: gravity of the piece defines
    "vertical", whatever the patch's mounting."""
    g = np.nanmean(acc, axis=0)
    norm = float(np.linalg.norm(g))
    if not (np.isfinite(norm) and norm > 0):
        return None
    return np.asarray((acc @ (g / norm) - 1.0) * G_M_S2, dtype=np.float64)


def _signals(rec: rr.RecordingStream, session: Any, placement: str, t0_ns: int,
             full_rate: bool) -> int:
    """The sensor's vertical acceleration at ``ACCEL/<placement>``, decimated by block means
    to about ``DECIMATED_HZ``; with ``full_rate`` also every channel at ``/signals``.
    Returns the samples read."""
    table = session.samples(placement)
    n = len(table.t_ns)
    if n == 0:
        return 0
    if full_rate:
        for group, (names, unit) in GROUPS.items():
            present = [c for c in names if c in table.columns]
            if present:
                rec.log(f"/signals/{placement}/{group}",
                        rr.SeriesLines(names=[f"{c} ({unit})" for c in present]), static=True)
        rec.log(f"/signals/{placement}/vertical", rr.SeriesLines(names="vertical (m/s²)"),
                static=True)
    has_acc = all(c in table.columns for c in ("ax", "ay", "az"))
    span_s = (int(table.t_ns[-1]) - int(table.t_ns[0])) * 1e-9
    factor = max(1, round((n - 1) / span_s / DECIMATED_HZ)) if span_s > 0 else 1
    piece = max(factor, _PIECE // factor * factor)  # whole blocks in each piece
    for lo in range(0, n, piece):
        hi = min(n, lo + piece)
        t = table.t_ns[lo:hi]
        if full_rate:
            for group, (names, _) in GROUPS.items():
                present = [c for c in names if c in table.columns]
                if not present:
                    continue
                block = np.stack([table.columns[c][lo:hi] for c in present],
                                 axis=1).astype(np.float64)
                scalars = block[:, 0] if block.shape[1] == 1 else block
                rec.send_columns(f"/signals/{placement}/{group}", indexes=[_duration(t, t0_ns)],
                                 columns=rr.Scalars.columns(scalars=scalars))
        if not has_acc:
            continue
        acc = np.stack([table.columns[c][lo:hi] for c in ("ax", "ay", "az")], axis=1)
        vert = _vertical(acc.astype(np.float64))
        if vert is None:
            continue
        if full_rate:
            rec.send_columns(f"/signals/{placement}/vertical", indexes=[_duration(t, t0_ns)],
                             columns=rr.Scalars.columns(scalars=vert))
        m = (len(t) // factor) * factor
        if m == 0:
            continue
        td = t[:m].reshape(-1, factor).mean(axis=1).astype(np.int64)
        rec.send_columns(bp.accel_path(placement), indexes=[_duration(td, t0_ns)],
                         columns=rr.Scalars.columns(scalars=vert[:m].reshape(-1, factor).mean(1)))
    return n


def _trials(rec: rr.RecordingStream, session: Any, t0_ns: int) -> dict[str, int]:
    """Trial lanes; returns trial_id -> time of its estimate (end of hold, else end), ns."""
    when: dict[str, int] = {}
    for tr in session.trials():
        label = bp.trial_label(tr.posture, tr.frequency_hz, tr.repeat)
        marks = [(tr.start_ns, f"{label} · {tr.status}")]
        if tr.hold_start_ns is not None:
            marks.append((tr.hold_start_ns, f"{label} · hold"))
        if tr.hold_end_ns is not None:
            marks.append((tr.hold_end_ns, f"{label} · after hold"))
        marks.append((tr.end_ns, "between trials"))
        for t_ns, state in marks:
            _at(rec, t_ns, t0_ns)
            rec.log("/trials/state", rr.StateChange(state=state))
        when[tr.trial_id] = tr.hold_end_ns if tr.hold_end_ns is not None else tr.end_ns
    return when


def _events(rec: rr.RecordingStream, session: Any, t0_ns: int) -> None:
    """The event log, and the exposure readings as scalars (as the live dashboard has them)."""
    for ev in session.events:
        _at(rec, ev.t_ns, t0_ns)
        line = bp.event_line(ev, (ev.t_ns - t0_ns) * 1e-9)
        if line is not None:
            text, warn = line
            rec.log(bp.EVENTS, rr.TextLog(
                text, level=rr.TextLogLevel.WARN if warn else rr.TextLogLevel.INFO))
        if ev.kind == "exposure":
            for path, value in bp.exposure_values(ev).items():
                rec.log(path, rr.Scalars(value))


def _health(rec: rr.RecordingStream, session: Any, t0_ns: int) -> None:
    for h in session.health:
        _at(rec, h.t_ns, t0_ns)
        rec.log(f"/health/{h.placement}/delivered_hz", rr.Scalars(h.delivered_hz))
        rec.log(f"/health/{h.placement}/drops", rr.Scalars(float(h.suspected_drops)))
        if h.battery_v is not None:
            rec.log(f"/health/{h.placement}/battery_v", rr.Scalars(h.battery_v))


def _estimates(rec: rr.RecordingStream, trials: Iterable[TrialEstimate], when: Mapping[str, int],
               t0_ns: int) -> int:
    """Per-trial |STHT| at ``/estimates/<estimator>/<location>``, one point per hold."""
    count = 0
    styled: set[str] = set()
    for tr in trials:
        t_ns = when.get(tr.trial_id)
        if t_ns is None:
            continue
        _at(rec, t_ns, t0_ns)
        for key, value in tr.stht.items():
            if value is None or not np.isfinite(value):
                continue
            if key not in styled:
                styled.add(key)
                est, _, loc = key.rpartition("/")
                rec.log(f"/estimates/{key}", rr.SeriesPoints(
                    names=f"{bp.NAMES.get(loc, loc)}, {est}",
                    colors=bp.COLORS.get(loc, bp.COLORS["model"]),
                    markers=_MARKERS.get(est, _SHAPE.Plus),
                    marker_sizes=5.0 if loc == "head" else 3.0), static=True)
            rec.log(f"/estimates/{key}", rr.Scalars(float(value)))
            count += 1
    return count


def _curves(rec: rr.RecordingStream, session: Any, res: ExportResults, when: Mapping[str, int],
            t0_ns: int) -> int:
    """The curves of the posture at the time cursor, as they stood then.

    ``/curves/<estimator>/running`` is the plot the view shows (``daq.live.curves``): it
    switches to a trial's posture when the trial starts and takes its estimate when its hold
    ends. ``/curves/<estimator>/<posture>/<location>`` hold each posture's points so far.
    The last state of each equals the session's curves table.
    """
    usable = [t for t in res.trials
              if (t.usable if t.usable is not None else t.status == "completed")
              and t.trial_id in when]
    starts = {tr.trial_id: tr.start_ns for tr in session.trials()}
    grid = sorted({t.frequency_hz for t in res.trials})
    marks = sorted([(starts.get(t.trial_id, when[t.trial_id]), 0, t) for t in res.trials
                    if t.trial_id in when] + [(when[t.trial_id], 1, t) for t in usable],
                   key=lambda m: (m[0], m[1]))
    count = 0
    for est in CURVE_ESTIMATORS:
        if not any(k.startswith(f"{est}/") for t in usable for k in t.stht):
            continue
        plot = CurvePlot(f"/curves/{est}/running",
                         lambda path, arch: rec.log(path, arch), grid)
        sums: dict[str, dict[str, dict[float, list[float]]]] = {}
        for t_ns, kind, tr in marks:
            _at(rec, t_ns, t0_ns)
            if kind == 1:
                per_loc = sums.setdefault(tr.posture, {})
                for loc in bp.LOCATIONS:
                    value = tr.stht.get(f"{est}/{loc}")
                    if value is not None and np.isfinite(value):
                        per_loc.setdefault(loc, {}).setdefault(tr.frequency_hz, []).append(value)
            measured = {loc: (sorted(by_f), [float(np.mean(by_f[f])) for f in sorted(by_f)])
                        for loc, by_f in sums.get(tr.posture, {}).items()}
            plot.draw(f"posture {tr.posture}", measured, res.model.get(tr.posture))
            if kind == 1:
                for loc, (freqs, mags) in measured.items():
                    rec.log(f"/curves/{est}/{tr.posture}/{loc}",
                            rr.Points2D(np.column_stack([freqs, mags]), colors=bp.COLORS[loc]))
                    count += 1
    return count


def _curve_table(rec: rr.RecordingStream, curves: pd.DataFrame) -> None:
    if curves.empty:
        return
    table = curves.sort_values(["estimator", "posture", "location", "frequency_hz"])
    lines = ["| " + " | ".join(CURVE_COLUMNS) + " |", "|" + "---|" * len(CURVE_COLUMNS)]
    for d in table.to_dict("records"):
        lines.append(f"| {d['posture']} | {float(d['frequency_hz']):g} | {d['estimator']} | "
                     f"{d['location']} | {float(d['stht_mean']):.3f} | {float(d['stht_sd']):.3f} | "
                     f"{d['n']} |")
    rec.log("/curves/table", rr.TextDocument("\n".join(lines), media_type="text/markdown"),
            static=True)


def export_blueprint(placements: Iterable[str] = (), postures: Iterable[str] = (),
                     full_rate: bool = False) -> rrb.Blueprint:
    """Layout for browsing a session, close to the live dashboard's: the trials and the
    acceleration left; the curves at the cursor, the per-trial estimates, exposure and the
    events right. ``full_rate`` adds a tab of every channel per sensor."""
    del postures  # the curve view follows the posture at the cursor
    window = 10.0
    left: list[rrb.Container | rrb.View] = [
        rrb.StateTimelineView(origin="/trials", name="Trials",
                              time_ranges=bp.scrolling(2 * window * 6, window * 6)),
        *bp.accel_views(bp.ACCEL, window),
    ]
    if full_rate:
        left.append(rrb.Tabs(*[
            rrb.TimeSeriesView(origin=f"/signals/{p}", name=f"{p}: every channel",
                               time_ranges=bp.scrolling(window / 2, window / 2))
            for p in placements], name="Full rate"))
    curves = [bp.curve_view(f"/curves/{est}/running", f"STHT vs frequency ({name})")
              for est, name in CURVE_ESTIMATORS.items()]
    right = rrb.Vertical(
        rrb.Tabs(*curves, rrb.TextDocumentView(origin="/curves/table", name="Curves table")),
        # the better estimator per location and the study's head; the others are in the file
        bp.so_far("/estimates", "STHT per trial (o lock-in, x study)",
                  contents=["/estimates/lockin/**", "/estimates/peak_ratio/head"]),
        bp.exposure_view(),
        bp.event_log(),
        row_shares=[1.4, 0.9, 0.7, 0.8],
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*left, row_shares=[0.35, 1.0, 1.0, 1.0][:len(left)]),
                       right, column_shares=[1.0, 1.0]),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"), collapse_panels=True)


def export_session(session: Session, results: SessionAnalysis | ExportResults,
                   path: str | Path, *,
                   model: Mapping[str, tuple[Any, Any]] | None = None,
                   full_rate: bool = False,
                   application_id: str = "wbv-session") -> ExportSummary:
    """Write ``session`` (a ``daq.session.Session``) and its analysis to the .rrd ``path``.

    ``results`` is an ``ExportResults`` or anything ``ExportResults.from_analysis`` adapts;
    ``model`` maps posture to (frequencies_hz, |STHT|) of the model curve; ``full_rate`` adds
    every channel of every sample (a file tens of times larger, slow to open in a browser).
    """
    res = ExportResults.from_analysis(results, model)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    name = str(session.metadata.get("session", {}).get("id", Path(session.path).stem))
    rec = rr.RecordingStream(application_id, recording_id=name)
    rec.set_sinks(rr.FileSink(str(out)))
    try:
        rec.send_recording_name(name)
        placements = tuple(session.placements)
        rec.send_blueprint(export_blueprint(placements, full_rate=full_rate))
        series_styles(rec.log)
        t0 = int(session.start_ns or 0)
        # the results first, the signals last: a viewer shows what it has read of the file,
        # and the curves matter more than the seconds of acceleration at the cursor
        when = _trials(rec, session, t0)
        _events(rec, session, t0)
        estimates = _estimates(rec, res.trials, when, t0)
        curves = _curves(rec, session, res, when, t0)
        _curve_table(rec, res.curves)
        _health(rec, session, t0)
        samples = sum(_signals(rec, session, p, t0, full_rate) for p in placements)
        meta = "\n".join(f"- **{k}**: " + ", ".join(f"{a}={b}" for a, b in v.items())
                         for k, v in session.metadata.items())
        rec.log("/session", rr.TextDocument(f"# Session {name}\n\n{meta}",
                                            media_type="text/markdown"), static=True)
        rec.flush(timeout_sec=60.0)
    finally:
        rec.disconnect()
    return ExportSummary(out, placements, samples, len(when), estimates, curves)


def open_viewer(path: str | Path) -> subprocess.Popen[bytes]:
    """Open an .rrd in the native viewer (``--rerun-view``), serving on 127.0.0.1 only."""
    exe = Path(sys.executable).parent / "rerun"
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        binary = Path(spec.origin).parent / "rerun"  # the binary, not the Python wrapper
        exe = binary if binary.is_file() else exe
    return subprocess.Popen([str(exe) if exe.is_file() else "rerun", "--bind", "127.0.0.1",
                             str(path)], stdin=subprocess.DEVNULL, start_new_session=True)
