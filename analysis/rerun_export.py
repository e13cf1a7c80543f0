"""A whole session as a Rerun recording for browsing (``analyze SESSION.mcap --rerun FILE.rrd``).

Full-rate signals on the ``time`` timeline (session clock, as in the live dashboard), trials as
a lane of annotated ranges, events as a log, per-trial estimates at the end of each hold, and
the STHT curves (measured and model) as bar charts over frequency.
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

from daq.live import blueprint as bp

G_M_S2 = 9.80665
TIMELINE = "time"
#: columns of one plotted group of a sensor, and their unit
GROUPS: dict[str, tuple[tuple[str, ...], str]] = {
    "acc": (("ax", "ay", "az"), "g"),
    "gyro": (("wx", "wy", "wz"), "deg/s"),
    "angle": (("roll", "pitch", "yaw"), "deg"),
    "temp": (("temp_c",), "degC"),
}
CURVE_COLUMNS = ("posture", "frequency_hz", "estimator", "location", "stht_mean", "stht_sd", "n")
_BAR_STEP_HZ = 0.1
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
    def from_analysis(cls, an: Any, model: Mapping[str, tuple[Any, Any]] | None = None
                      ) -> ExportResults:
        """Adapt a session analysis (``.trials`` of per-trial results with ``.stht``, and
        ``.curves()``) or pass an ``ExportResults`` through."""
        if isinstance(an, ExportResults):
            return an if model is None else cls(an.trials, an.curves, model)
        trials = [
            TrialEstimate(
                trial_id=str(r.trial_id), posture=str(r.posture),
                frequency_hz=float(r.frequency_hz), repeat=int(r.repeat), status=str(r.status),
                stht=dict(getattr(r, "stht", {}) or {}), flags=tuple(getattr(r, "flags", ()) or ()),
            )
            for r in getattr(an, "trials", [])
        ]
        curves = pd.DataFrame(an.curves() if callable(getattr(an, "curves", None)) else an.curves)
        return cls(trials, curves, dict(model) if model is not None else _default_model(an, curves))


def _default_model(an: Any, curves: pd.DataFrame) -> dict[str, tuple[Any, Any]]:
    """The simulated subject's true model curves if known, else the nominal ones; {} if none."""
    if curves.empty or not callable(getattr(an, "postures", None)):
        return {}
    try:
        from analysis.session_report import model_curves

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


def _signals(rec: rr.RecordingStream, session: Any, placement: str, t0_ns: int) -> int:
    table = session.samples(placement)
    n = len(table.t_ns)
    if n == 0:
        return 0
    for group, (names, unit) in GROUPS.items():
        present = [c for c in names if c in table.columns]
        if present:
            rec.log(f"/signals/{placement}/{group}",
                    rr.SeriesLines(names=[f"{c} ({unit})" for c in present]), static=True)
    rec.log(f"/signals/{placement}/vertical", rr.SeriesLines(names="vertical (m/s²)"), static=True)
    for lo in range(0, n, _PIECE):
        hi = min(n, lo + _PIECE)
        t = table.t_ns[lo:hi]
        for group, (names, _) in GROUPS.items():
            present = [c for c in names if c in table.columns]
            if not present:
                continue
            block = np.stack([table.columns[c][lo:hi] for c in present], axis=1).astype(np.float64)
            scalars = block[:, 0] if block.shape[1] == 1 else block
            rec.send_columns(f"/signals/{placement}/{group}", indexes=[_duration(t, t0_ns)],
                             columns=rr.Scalars.columns(scalars=scalars))
        if all(c in table.columns for c in ("ax", "ay", "az")):
            acc = np.stack([table.columns[c][lo:hi] for c in ("ax", "ay", "az")], axis=1)
            acc = acc.astype(np.float64)
            # Gravity of this piece defines "vertical", whatever the patch's mounting.
            g = np.nanmean(acc, axis=0)
            norm = float(np.linalg.norm(g))
            if np.isfinite(norm) and norm > 0:
                vert = (acc @ (g / norm) - 1.0) * G_M_S2
                rec.send_columns(f"/signals/{placement}/vertical", indexes=[_duration(t, t0_ns)],
                                 columns=rr.Scalars.columns(scalars=vert))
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
        line = bp.event_line(ev)
        if line is not None:
            text, warn = line
            rec.log(bp.EVENTS, rr.TextLog(
                text, level=rr.TextLogLevel.WARN if warn else rr.TextLogLevel.INFO))
        if ev.kind == "exposure":
            for key, value in (ev.extra or {}).items():
                if key in bp.EXPOSURE_SERIES and isinstance(value, (int, float)) \
                        and not isinstance(value, bool):
                    rec.log(f"{bp.EXPOSURE}/{key}", rr.Scalars(float(value)))


def _health(rec: rr.RecordingStream, session: Any, t0_ns: int) -> None:
    for h in session.health:
        _at(rec, h.t_ns, t0_ns)
        rec.log(f"/health/{h.placement}/delivered_hz", rr.Scalars(h.delivered_hz))
        rec.log(f"/health/{h.placement}/drops", rr.Scalars(float(h.suspected_drops)))
        if h.battery_v is not None:
            rec.log(f"/health/{h.placement}/battery_v", rr.Scalars(h.battery_v))


def _estimates(rec: rr.RecordingStream, trials: Iterable[TrialEstimate], when: Mapping[str, int],
               t0_ns: int) -> int:
    count = 0
    for tr in trials:
        t_ns = when.get(tr.trial_id)
        if t_ns is None:
            continue
        _at(rec, t_ns, t0_ns)
        for key, value in tr.stht.items():
            if value is not None and np.isfinite(value):
                rec.log(f"/estimates/{key}", rr.Scalars(float(value)))
                count += 1
    return count


def _curves(rec: rr.RecordingStream, curves: pd.DataFrame,
            model: Mapping[str, tuple[Any, Any]]) -> int:
    """Bar charts ``/curves/<estimator>/<posture>/<location|model>`` (static) and a table."""
    if curves.empty:
        return 0
    count = 0
    for (est, posture), g in curves.groupby(["estimator", "posture"], sort=True):
        locations = sorted(g["location"].unique())
        freqs = np.sort(g["frequency_hz"].unique()).astype(np.float64)
        n_series = len(locations) + (1 if posture in model else 0)
        offsets = (np.arange(n_series) - (n_series - 1) / 2) * _BAR_STEP_HZ
        for i, loc in enumerate(locations):
            rows = g[g["location"] == loc].set_index("frequency_hz").reindex(freqs)
            rec.log(f"/curves/{est}/{posture}/{loc}",
                    rr.BarChart(rows["stht_mean"].fillna(0.0).to_numpy(np.float64),
                                abscissa=freqs + offsets[i],
                                widths=[_BAR_STEP_HZ * 0.9] * len(freqs)), static=True)
            count += 1
        if posture in model:
            mf, mm = (np.asarray(x, dtype=np.float64) for x in model[str(posture)])
            rec.log(f"/curves/{est}/{posture}/model",
                    rr.BarChart(np.interp(freqs, mf, mm), abscissa=freqs + offsets[-1],
                                widths=[_BAR_STEP_HZ * 0.9] * len(freqs), color=(150, 150, 150)),
                    static=True)
    table = curves.sort_values(["estimator", "posture", "location", "frequency_hz"])
    lines = ["| " + " | ".join(CURVE_COLUMNS) + " |", "|" + "---|" * len(CURVE_COLUMNS)]
    for d in table.to_dict("records"):
        lines.append(f"| {d['posture']} | {float(d['frequency_hz']):g} | {d['estimator']} | "
                     f"{d['location']} | {float(d['stht_mean']):.3f} | {float(d['stht_sd']):.3f} | "
                     f"{d['n']} |")
    rec.log("/curves/table", rr.TextDocument("\n".join(lines), media_type="text/markdown"),
            static=True)
    return count


def export_blueprint(placements: Iterable[str], postures: Iterable[str],
                     estimator: str = "lockin") -> rrb.Blueprint:
    """Layout for browsing a session: signals left, trials, estimates and curves right."""
    signals = rrb.Vertical(*[
        rrb.TimeSeriesView(origin=f"/signals/{p}/vertical", name=f"{p} vertical (m/s²)")
        for p in placements
    ], name="Signals")
    curve_views: list[rrb.View] = [
        rrb.BarChartView(origin=f"/curves/{estimator}/{p}", name=f"{estimator} STHT {p}")
        for p in postures
    ]
    curve_views.append(rrb.TextDocumentView(origin="/curves/table", name="Curves table"))
    right = rrb.Vertical(
        rrb.StateTimelineView(origin="/trials", name="Trials"),
        rrb.TimeSeriesView(origin="/estimates", name="Per-trial STHT"),
        rrb.Tabs(*curve_views, name="STHT curves"),
        rrb.TextLogView(origin="/events", name="Events"),
    )
    return rrb.Blueprint(rrb.Horizontal(signals, right, column_shares=[1.2, 1.0]),
                         rrb.TimePanel(timeline=TIMELINE), collapse_panels=False)


def export_session(session: Any, results: Any, path: str | Path, *,
                   model: Mapping[str, tuple[Any, Any]] | None = None,
                   application_id: str = "wbv-session") -> ExportSummary:
    """Write ``session`` (a ``daq.session.Session``) and its analysis to the .rrd ``path``.

    ``results`` is an ``ExportResults`` or anything ``ExportResults.from_analysis`` adapts;
    ``model`` maps posture to (frequencies_hz, |STHT|) of the model curve.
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
        postures = sorted(set(res.curves["posture"])) if not res.curves.empty else []
        rec.send_blueprint(export_blueprint(placements, postures))
        t0 = int(session.start_ns or 0)
        samples = sum(_signals(rec, session, p, t0) for p in placements)
        when = _trials(rec, session, t0)
        _events(rec, session, t0)
        _health(rec, session, t0)
        estimates = _estimates(rec, res.trials, when, t0)
        curves = _curves(rec, res.curves, res.model)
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
