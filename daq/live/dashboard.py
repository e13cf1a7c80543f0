"""The live Rerun dashboard: a Bus subscriber that turns stream items into a lab-screen view.

It must never disturb the session: every rerun call is guarded, the first failure is warned
about once, and ``__call__`` never raises. What it logs is decimated (about 200 Hz a sensor,
sent to a viewer in ~100 ms batches) so a 3-hour session costs little CPU and bounded viewer
memory.

A saved .rrd is written by its own recording stream of the same recording, the *archive*: it
gets the same rows in few, large chunks, because every chunk costs 0.6-1.4 kB in the file (its
Arrow schema and Rerun metadata, LZ4-compressed, and its footer entry) whatever its size. At the
viewer's pace (a chunk per ~0.1 s and sensor, one per row of each ~1 Hz entity) the file grew
~80 kB/s in real time, three quarters of it that overhead; now ~20 kB/s, nearly all of it the
~800 samples/s themselves (~23 B each once compressed: row id, time and float64 value).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from daq.live import blueprint as bp
from daq.stream import PLACEMENTS, Event, Health, SampleBatch, StreamItem

log = logging.getLogger(__name__)

G_M_S2 = 9.80665

#: ``estimate(seat, head, t_s, f_hz) -> complex`` head/seat transmissibility at the drive
#: frequency; injected by the CLI from ``analysis.signals`` (``daq`` never imports ``analysis``).
Series = NDArray[np.float64]
Estimator = Callable[[Series, Series, Series, float], complex]

#: posture -> (frequencies_hz, |STHT|) of the model, drawn beside the measured curve.
ModelCurves = Mapping[str, tuple[Any, Any]]

TRIAL_KINDS = ("prompt", "settle", "hold_start", "hold_end", "trial_end", "rest")
_PHASE_NAMES = {
    "prompt": "announced", "settle": "settling", "hold_start": "hold (steady)",
    "hold_end": "hold over", "trial_end": "done", "rest": "rest",
}
#: half the bar spacing between measured locations and the model at one frequency, Hz
_BAR_OFFSET_HZ = 0.12

#: span of one acceleration chunk sent to the archive (the .rrd file), s
ARCHIVE_BATCH_S = 10.0
#: the archive's batcher flushes the other (~1 Hz) entities this often, s of wall time
ARCHIVE_FLUSH_TICK_S = 20.0
#: unchanged markdown (health table, trial card) is logged again after this long, s
TEXT_REFRESH_S = 30.0


def archive_recording(application_id: str, recording_id: str | None = None) -> rr.RecordingStream:
    """A recording stream for the archive (.rrd file): rows batched into few, large chunks."""
    return rr.RecordingStream(
        application_id, recording_id=recording_id,
        batcher_config=rr.ChunkBatcherConfig(flush_tick=ARCHIVE_FLUSH_TICK_S),
    )


@dataclass
class _Sensor:
    """Decimation and gravity state of one sensor."""

    factor: int = 0
    gravity: NDArray[np.float64] | None = None
    carry_t: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    carry_a: NDArray[np.float64] = field(default_factory=lambda: np.empty((0, 3)))
    hold_t: list[NDArray[np.float64]] = field(default_factory=list)
    hold_v: list[NDArray[np.float64]] = field(default_factory=list)


@dataclass
class _Lane:
    """One recording stream logged to, with its own span of an acceleration batch, s."""

    rec: rr.RecordingStream
    batch_s: float
    #: placement -> decimated (times, values) not sent yet
    out_t: dict[str, list[NDArray[np.float64]]] = field(default_factory=dict)
    out_v: dict[str, list[NDArray[np.float64]]] = field(default_factory=dict)


@dataclass
class DashboardStats:
    """Counters of what the dashboard did, for tests and the benchmark."""

    items: int = 0
    sends: int = 0
    samples_in: int = 0
    samples_out: int = 0
    estimates: int = 0
    errors: int = 0


class Dashboard:
    """Bus subscriber logging a session to one or two ``rr.RecordingStream`` (sinks set).

    ``recording`` streams to the viewers, ``archive`` (see ``archive_recording``) to an .rrd
    file; either may be None, not both. Both get every entity; they differ only in how the
    acceleration is batched. ``decimate_to_hz`` is the logged rate per sensor, Hz; ``batch_s``
    the span of one ``send_columns`` call to ``recording``, s, and ``archive_batch_s`` to
    ``archive``; ``gravity_tau_s`` the time constant of the running gravity
    estimate that defines "vertical", s; ``estimate_every_s`` the live STHT update period, s;
    ``t0_ns`` the clock time shown as zero on the timeline (the session's start).
    """

    def __init__(
        self,
        recording: rr.RecordingStream | None = None,
        *,
        archive: rr.RecordingStream | None = None,
        archive_batch_s: float = ARCHIVE_BATCH_S,
        estimate: Estimator | None = None,
        model_curves: ModelCurves | None = None,
        postures: Sequence[str] = (),
        decimate_to_hz: float = 200.0,
        batch_s: float = 0.1,
        window_s: float = 8.0,
        gravity_tau_s: float = 5.0,
        estimate_every_s: float = 1.0,
        on_close: Callable[[], None] | None = None,
        viewer_lost: Callable[[], str | None] | None = None,
        stop_when_lost: bool = False,
        t0_ns: int = 0,
    ) -> None:
        if recording is None and archive is None:
            raise ValueError("a dashboard needs a recording, an archive or both")
        self._lanes = [_Lane(rec, span) for rec, span in ((recording, batch_s),
                                                            (archive, archive_batch_s))
                       if rec is not None]
        #: the viewers' lane, dropped when a viewer is lost while the archive goes on
        self._viewer_lane = self._lanes[0] if recording is not None else None
        self.estimate = estimate
        self.model_curves = dict(model_curves or {})
        self.decimate_to_hz = decimate_to_hz
        self.batch_s = batch_s
        self.window_s = window_s
        self.gravity_tau_s = gravity_tau_s
        self.estimate_every_s = estimate_every_s
        self.stats = DashboardStats()
        self.warnings: list[str] = []
        self._on_close = on_close
        self._viewer_lost = viewer_lost
        self._stop_when_lost = stop_when_lost
        self._lost_warned = False
        self._stopped = False
        self._closed = False
        self._postures: list[str] = list(dict.fromkeys([*postures, *self.model_curves]))
        self._sensors: dict[str, _Sensor] = {}
        self._trial: Event | None = None
        self._phase: str = ""
        self._phase_start_s = 0.0
        self._phase_duration_s: float | None = None
        self._in_hold = False
        self._hold_start_s = 0.0
        self._last_estimate_s = -math.inf
        self._live: dict[str, complex] = {}
        self._now_s = 0.0
        #: posture -> location -> frequency_hz -> [|STHT| of each completed hold]
        self._curves: dict[str, dict[str, dict[float, list[float]]]] = {}
        self._pending_hold: dict[str, complex] = {}
        self._health: dict[str, Health] = {}
        #: entity path -> (the last text logged there, when, s)
        self._texts: dict[str, tuple[str, float]] = {}
        self._t0_ns = t0_ns  # clock time of the session's start: the timeline's zero
        self._guard(self._start)

    def _sec(self, t_ns: int) -> float:
        """Session time of a clock time, s."""
        return (t_ns - self._t0_ns) * 1e-9

    # -- guarded rerun access ---------------------------------------------------------

    def _guard(self, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
        except Exception as exc:
            self.stats.errors += 1
            if self.stats.errors == 1:
                msg = (f"live dashboard: {exc}; the session goes on "
                       "(further dashboard errors are not shown)")
                log.warning(msg)
                self.warnings.append(msg)

    def _start(self) -> None:
        self._send_blueprint()
        for p in PLACEMENTS:
            self._log(bp.accel_path(p), rr.SeriesLines(names=f"{p} vertical"), static=True)
        for head in bp.HEAD_PLACEMENTS:
            self._log(f"{bp.STHT_LIVE}/{head}", rr.SeriesLines(names=f"|{head}/seat|"),
                      static=True)
        self._log_text(bp.TRIAL, "*Waiting for the first trial…*")
        for posture in self._postures:
            self._log_curve(posture)

    def _at(self, t_s: float) -> None:
        for lane in self._lanes:
            lane.rec.set_time(bp.TIMELINE, duration=t_s)

    def _log(self, path: str, archetype: Any, *, static: bool = False) -> None:
        for lane in self._lanes:
            lane.rec.log(path, archetype, static=static)

    def _log_text(self, path: str, text: str) -> None:
        """A markdown document at ``path``, unless the same text was logged there lately.

        Unchanged text is still logged every ``TEXT_REFRESH_S`` so that a viewer dropping its
        oldest data (the memory limit) never drops the panel's only row.
        """
        last = self._texts.get(path)
        if last is not None and last[0] == text and self._now_s - last[1] < TEXT_REFRESH_S:
            return
        self._texts[path] = (text, self._now_s)
        self._log(path, rr.TextDocument(text, media_type="text/markdown"))

    def _send_blueprint(self) -> None:
        blueprint = bp.live_blueprint(self._postures, window_s=self.window_s)
        for lane in self._lanes:
            lane.rec.send_blueprint(blueprint)

    # -- the subscriber ---------------------------------------------------------------

    def __call__(self, item: StreamItem) -> None:
        """Take one stream item; never raises."""
        if self._closed or self._stopped:
            return
        self.stats.items += 1
        try:
            if isinstance(item, SampleBatch):
                self._on_batch(item)
            elif isinstance(item, Event):
                self._on_event(item)
            elif isinstance(item, Health):
                self._on_health(item)
        except Exception as exc:
            self._guard(_raise, exc)

    def close(self) -> None:
        """Send what is buffered, flush (bounded wait) and detach from the sinks."""
        if self._closed:
            return
        self._closed = True
        if not self._stopped:
            for lane in self._lanes:
                for placement in list(lane.out_t):
                    self._guard(self._send, lane, placement)

            def _flush(rec: rr.RecordingStream) -> None:
                try:
                    rec.flush(timeout_sec=5.0)
                except Exception:
                    if not self._lost_warned:  # a lost viewer was already reported
                        raise

            for lane in self._lanes:
                self._guard(_flush, lane.rec)
                self._guard(lane.rec.disconnect)
        if self._on_close is not None:
            self._guard(self._on_close)

    # -- samples ----------------------------------------------------------------------

    def _on_batch(self, batch: SampleBatch) -> None:
        cols = batch.columns
        n = len(batch)
        if n == 0 or not all(k in cols for k in ("ax", "ay", "az")):
            return
        self.stats.samples_in += n
        s = self._sensors.setdefault(batch.placement, _Sensor())
        t = (batch.t_ns - self._t0_ns).astype(np.float64) * 1e-9
        a = np.stack([cols["ax"], cols["ay"], cols["az"]], axis=1).astype(np.float64)
        if s.factor == 0:
            if n < 2 or t[-1] <= t[0]:
                s.factor = 1
            else:
                fs_hz = (n - 1) / (t[-1] - t[0])
                s.factor = max(1, round(fs_hz / self.decimate_to_hz))
        if s.carry_t.size:
            t = np.concatenate([s.carry_t, t])
            a = np.concatenate([s.carry_a, a])
        m = (t.shape[0] // s.factor) * s.factor
        s.carry_t, s.carry_a = t[m:], a[m:]
        if m == 0:
            return
        # Block means: a boxcar anti-alias filter, ample for 1-20 Hz drives at ~200 Hz.
        td = t[:m].reshape(-1, s.factor).mean(axis=1)
        ad = a[:m].reshape(-1, s.factor, 3).mean(axis=1)
        mean = ad.mean(axis=0)
        if s.gravity is None:
            s.gravity = mean
        else:
            span_s = td[-1] - td[0] + 1.0 / self.decimate_to_hz
            alpha = 1.0 - math.exp(-span_s / self.gravity_tau_s)
            s.gravity = s.gravity + alpha * (mean - s.gravity)
        norm = float(np.linalg.norm(s.gravity))
        unit = s.gravity / norm if norm > 0 else np.array([0.0, 0.0, 1.0])
        vert = (ad @ unit - 1.0) * G_M_S2
        self.stats.samples_out += int(td.shape[0])
        for lane in self._lanes:
            out_t = lane.out_t.setdefault(batch.placement, [])
            out_t.append(td)
            lane.out_v.setdefault(batch.placement, []).append(vert)
            if out_t[-1][-1] - out_t[0][0] >= lane.batch_s:
                self._guard(self._send, lane, batch.placement)
        if self._in_hold:
            in_hold = td >= self._hold_start_s
            s.hold_t.append(td[in_hold])
            s.hold_v.append(vert[in_hold])
        self._now_s = max(self._now_s, float(td[-1]))
        if self._in_hold and batch.placement == "seat" and \
                self._now_s - self._last_estimate_s >= self.estimate_every_s:
            self._last_estimate_s = self._now_s
            self._guard(self._estimate_live)
            self._guard(self._log_trial_doc)

    def _send(self, lane: _Lane, placement: str) -> None:
        out_t, out_v = lane.out_t.get(placement), lane.out_v.get(placement)
        if not out_t or not out_v:
            return
        t = np.concatenate(out_t)
        v = np.concatenate(out_v)
        out_t.clear()
        out_v.clear()
        lane.rec.send_columns(
            bp.accel_path(placement),
            indexes=[rr.TimeColumn(bp.TIMELINE, duration=t)],
            columns=rr.Scalars.columns(scalars=v),
        )
        self.stats.sends += 1

    # -- STHT -------------------------------------------------------------------------

    def _hold_series(self, placement: str) -> tuple[Series, Series] | None:
        s = self._sensors.get(placement)
        if s is None or not s.hold_t:
            return None
        return np.concatenate(s.hold_t), np.concatenate(s.hold_v)

    def _compute(self) -> dict[str, complex]:
        """|STHT| of the hold so far for each head sensor, against the seat."""
        trial = self._trial
        if self.estimate is None or trial is None or not trial.frequency_hz:
            return {}
        seat = self._hold_series("seat")
        if seat is None or seat[0].shape[0] < 4:
            return {}
        t_seat, v_seat = seat
        out: dict[str, complex] = {}
        for head in bp.HEAD_PLACEMENTS:
            hs = self._hold_series(head)
            if hs is None or hs[0].shape[0] < 4:
                continue
            # Put the head on the seat's sample times: the estimator takes one time base.
            lo, hi = max(t_seat[0], hs[0][0]), min(t_seat[-1], hs[0][-1])
            keep = (t_seat >= lo) & (t_seat <= hi)
            if keep.sum() < 4:
                continue
            t = t_seat[keep]
            head_v = np.interp(t, hs[0], hs[1])
            out[head] = complex(self.estimate(v_seat[keep], head_v, t, float(trial.frequency_hz)))
        self.stats.estimates += 1
        return out

    def _estimate_live(self) -> None:
        self._live = self._compute()
        if not self._live:
            return
        self._at(self._now_s)
        for head, h in self._live.items():
            self._log(f"{bp.STHT_LIVE}/{head}", rr.Scalars(abs(h)))

    def _finish_hold(self, ev: Event) -> None:
        self._live = self._compute()
        self._pending_hold = dict(self._live)
        self._at(self._sec(ev.t_ns))
        for head, h in self._live.items():
            self._log(f"{bp.STHT_TRIAL}/{head}", rr.Scalars(abs(h)))

    def _add_to_curve(self, ev: Event) -> None:
        if not self._pending_hold or ev.posture is None or ev.frequency_hz is None:
            return
        per_loc = self._curves.setdefault(ev.posture, {})
        for head, h in self._pending_hold.items():
            per_loc.setdefault(head, {}).setdefault(float(ev.frequency_hz), []).append(abs(h))
        self._pending_hold = {}
        if ev.posture not in self._postures:
            self._postures.append(ev.posture)
            self._send_blueprint()
        self._log_curve(ev.posture)

    def _log_curve(self, posture: str) -> None:
        measured = self._curves.get(posture, {})
        freqs = sorted({f for loc in measured.values() for f in loc})
        model = self.model_curves.get(posture)
        if not freqs and model is not None:
            # Before any hold, show the model alone at its own frequencies.
            mf = np.asarray(model[0], dtype=np.float64)
            freqs = [float(f) for f in mf[:: max(1, mf.shape[0] // 12)]]
        if not freqs:
            return
        f = np.asarray(freqs, dtype=np.float64)
        n_series = len(bp.HEAD_PLACEMENTS) + 1
        offsets = (np.arange(n_series) - (n_series - 1) / 2) * _BAR_OFFSET_HZ
        width = _BAR_OFFSET_HZ * 0.9
        for i, head in enumerate(bp.HEAD_PLACEMENTS):
            loc = measured.get(head, {})
            vals = np.array([np.mean(loc[x]) if x in loc else np.nan for x in freqs])
            if np.isfinite(vals).any():
                self._log(f"{bp.curve_path(posture)}/{head}",
                          rr.BarChart(np.nan_to_num(vals), abscissa=f + offsets[i],
                                      widths=[width] * len(freqs)), static=True)
        if model is not None:
            mvals = np.interp(f, np.asarray(model[0], dtype=np.float64),
                              np.asarray(model[1], dtype=np.float64))
            self._log(f"{bp.curve_path(posture)}/model",
                      rr.BarChart(mvals, abscissa=f + offsets[-1], widths=[width] * len(freqs),
                                  color=(150, 150, 150)), static=True)

    # -- events and health ------------------------------------------------------------

    def _on_event(self, ev: Event) -> None:
        t_s = self._sec(ev.t_ns)
        self._now_s = max(self._now_s, t_s)
        self._guard(self._log_event, ev)
        if ev.kind in TRIAL_KINDS:
            self._trial = ev
            self._phase = ev.kind
            self._phase_start_s = t_s
            dur = ev.extra.get("duration_s") if ev.extra else None
            self._phase_duration_s = float(dur) if isinstance(dur, (int, float)) else None
            if ev.kind == "hold_start":
                self._in_hold = True
                self._live = {}
                self._last_estimate_s = t_s
                self._hold_start_s = t_s
                for s in self._sensors.values():
                    s.hold_t.clear()
                    s.hold_v.clear()
            elif ev.kind == "hold_end" and self._in_hold:
                self._in_hold = False
                self._guard(self._finish_hold, ev)
            elif ev.kind == "trial_end":
                self._in_hold = False
                if ev.outcome in (None, "completed"):
                    self._guard(self._add_to_curve, ev)
                self._pending_hold = {}
            self._guard(self._log_phase, ev)
            self._guard(self._log_trial_doc)
        elif ev.kind == "exposure":
            self._guard(self._log_exposure, ev)

    def _log_event(self, ev: Event) -> None:
        line = bp.event_line(ev)
        if line is None:
            return
        self._at(self._sec(ev.t_ns))
        text, warn = line
        level = rr.TextLogLevel.WARN if warn else rr.TextLogLevel.INFO
        self._log(bp.EVENTS, rr.TextLog(text, level=level))

    def _log_phase(self, ev: Event) -> None:
        self._at(self._sec(ev.t_ns))
        label = bp.trial_label(ev.posture, ev.frequency_hz, ev.repeat)
        state = "rest" if ev.kind == "rest" else f"{label} {_PHASE_NAMES[ev.kind]}"
        self._log(bp.PHASE, rr.StateChange(state=state))

    def _log_trial_doc(self) -> None:
        ev = self._trial
        if ev is None:
            return
        repeat = "?" if ev.repeat is None else ev.repeat
        lines = [f"## {ev.posture or '?'} · {_fmt(ev.frequency_hz, '.1f')} Hz · repeat {repeat}",
                 "", f"**Phase:** {_PHASE_NAMES.get(self._phase, self._phase)}  "]
        elapsed = self._now_s - self._phase_start_s
        if self._phase_duration_s is not None:
            lines.append(f"**Time left:** {max(0.0, self._phase_duration_s - elapsed):.0f} s  ")
        else:
            lines.append(f"**In phase for:** {elapsed:.0f} s  ")
        if self._live:
            lines.append("")
            lines.append("| STHT (live) | " + " | ".join(self._live) + " |")
            lines.append("|---|" + "---|" * len(self._live))
            mags = " | ".join(f"{abs(h):.3f}" for h in self._live.values())
            lines.append(f"| magnitude | {mags} |")
        lines.append("")
        lines.append(f"trial `{ev.trial_id}`")
        self._at(self._now_s)
        self._log_text(bp.TRIAL, "\n".join(lines))

    def _log_exposure(self, ev: Event) -> None:
        self._at(self._sec(ev.t_ns))
        for key, value in (ev.extra or {}).items():
            if key in bp.EXPOSURE_SERIES and isinstance(value, (int, float)) \
                    and not isinstance(value, bool):
                self._log(f"{bp.EXPOSURE}/{key}", rr.Scalars(float(value)))

    def _check_viewer(self) -> None:
        msg = self._viewer_lost() if self._viewer_lost is not None else None
        if msg is None or self._lost_warned:
            return
        self._lost_warned = True
        if self._stop_when_lost:
            # Nothing else to write to: stop rather than buffer for a viewer that is gone.
            msg += "; live dashboard stopped, the session goes on"
            self._stopped = True
            for lane in self._lanes:
                self._guard(lane.rec.disconnect)
        elif self._viewer_lane is not None and len(self._lanes) > 1:
            # Stop sending to the viewers (their client would buffer without end); the
            # archive has its own stream and keeps everything.
            msg += "; live view stopped, the session and its .rrd file go on"
            self._guard(self._viewer_lane.rec.disconnect)
            self._lanes.remove(self._viewer_lane)
            self._viewer_lane = None
        else:
            msg += "; the session and the live recording go on"
        log.warning(msg)
        self.warnings.append(msg)

    @property
    def viewing(self) -> bool:
        """Whether the dashboard still streams to viewers."""
        return self._viewer_lane is not None and not self._stopped

    def _on_health(self, h: Health) -> None:
        self._check_viewer()
        if self._stopped:
            return
        self._health[h.placement] = h
        self._now_s = max(self._now_s, self._sec(h.t_ns))
        self._guard(self._log_health, h)
        if self._phase and not self._in_hold:
            # Keep "time left" moving between holds too.
            self._guard(self._log_trial_doc)

    def _log_health(self, h: Health) -> None:
        self._at(self._sec(h.t_ns))
        base = f"{bp.HEALTH}/{h.placement}"
        self._log(f"{base}/delivered_hz", rr.Scalars(h.delivered_hz))
        self._log(f"{base}/drops", rr.Scalars(float(h.suspected_drops)))
        if h.battery_v is not None:
            self._log(f"{base}/battery_v", rr.Scalars(h.battery_v))
        rows = ["| sensor | link | rate (Hz) | drops | checksum err | battery (V) | note |",
                "|---|---|---|---|---|---|---|"]
        for p, x in sorted(self._health.items()):
            batt = "—" if x.battery_v is None else f"{x.battery_v:.2f}"
            link = "ok" if x.connected else "**LOST**"
            rows.append(f"| {p} | {link} | {x.delivered_hz:.0f} / {x.configured_hz:.0f} | "
                        f"{x.suspected_drops} | {x.checksum_errors} | {batt} | {x.message} |")
        self._log_text(f"{bp.HEALTH}/summary", "\n".join(rows))


def _raise(exc: Exception) -> None:
    raise exc


def _fmt(x: float | None, spec: str) -> str:
    return "?" if x is None else format(x, spec)

