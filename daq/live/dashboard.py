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

How far behind a viewer is: the Rerun SDK cannot know what a viewer has drawn. What it can
know is whether the viewers' link takes the data (``daq.live.sinks.LinkProbe`` times a flush);
a link that takes nothing for ``STALL_S`` is dropped before the SDK's send queue fills and
would block the session. Every trial card carries the wall-clock time it was sent, which the
operator's terminal panel also shows: a view that fell behind shows an old time.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from daq.events import TRIAL_KINDS, EventKind, Outcome
from daq.live import blueprint as bp
from daq.live.blueprint import series_styles
from daq.live.card import CardState, Progress, card_for, health_table, trial_card
from daq.live.curves import CurvePlot, LivePoint, model_at
from daq.live.hold import Estimator, PostureCurves, SensorState, hold_stht
from daq.stream import Event, Health, SampleBatch, StreamItem

log = logging.getLogger(__name__)

#: posture -> (frequencies_hz, |STHT|) of the model, drawn beside the measured curve.
CurvesByPosture = Mapping[str, tuple[Any, Any]]

_PHASE_NAMES = {
    "prompt": "announced", "settle": "settling", "hold_start": "hold (steady)",
    "hold_end": "hold over", "trial_end": "done", "rest": "rest",
}

#: span of one acceleration chunk sent to the archive (the .rrd file), s
ARCHIVE_BATCH_S = 10.0
#: unchanged markdown (health table, trial card) is logged again after this long, s
TEXT_REFRESH_S = 30.0
#: a viewers' link that has taken nothing for this long is dropped, s
STALL_S = 30.0
#: how long closing waits for a stream to take what is left, s
CLOSE_FLUSH_S = 5.0


@dataclass
class _Lane:
    """One recording stream logged to, with its own span of an acceleration batch, s, and
    every how many decimated samples it sends (``step``)."""

    rec: rr.RecordingStream
    batch_s: float
    step: int = 1
    archive: bool = False
    #: placement -> decimated (times, values) not sent yet
    out_t: dict[str, list[NDArray[np.float64]]] = field(default_factory=dict)
    out_v: dict[str, list[NDArray[np.float64]]] = field(default_factory=dict)
    #: placement -> samples seen, for a ``step`` that runs on across batches
    seen: dict[str, int] = field(default_factory=dict)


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

    ``recording`` streams to the viewers, ``archive`` (``daq.live.sinks.archive_recording``)
    to an .rrd file; either may be None, not both. Both get every entity shown (the archive also the
    health scalars that no panel plots); they differ in how the acceleration is batched and
    thinned. ``decimate_to_hz`` is the rate per sensor of the archive, Hz, ``viewer_hz`` that
    of the viewers; ``batch_s`` the span of one ``send_columns`` call to ``recording``, s, and
    ``archive_batch_s`` to ``archive``. A viewer rendering in software fell behind less with
    fewer, larger messages: in one run of two web viewers side by side, 0.25 s batches at
    100 Hz were 46 s behind where 0.1 s at 200 Hz were 77 s. ``gravity_tau_s`` is the time
    constant of the running gravity
    estimate that defines "vertical", s; ``estimate_every_s`` the live STHT update period, s;
    ``t0_ns`` the clock time shown as zero on the timeline (the session's start).
    ``progress`` knows the plan (trial N of M, time left); ``wall_clock`` gives the time
    printed on the trial card (s since the epoch; None: no clock on the card);
    ``link_lag`` says how far behind the viewers' link is, s (``sinks.LinkProbe.lag_s``).
    """

    def __init__(
        self,
        recording: rr.RecordingStream | None = None,
        *,
        archive: rr.RecordingStream | None = None,
        archive_batch_s: float = ARCHIVE_BATCH_S,
        estimate: Estimator | None = None,
        model_curves: CurvesByPosture | None = None,
        postures: Sequence[str] = (),
        progress: Progress | None = None,
        decimate_to_hz: float = 200.0,
        viewer_hz: float = 100.0,
        batch_s: float = 0.25,
        window_s: float = 8.0,
        gravity_tau_s: float = 5.0,
        estimate_every_s: float = 1.0,
        on_close: Callable[[], None] | None = None,
        viewer_lost: Callable[[], str | None] | None = None,
        stop_when_lost: bool = False,
        t0_ns: int = 0,
        wall_clock: Callable[[], float] | None = time.time,
        link_lag: Callable[[], float | None] | None = None,
    ) -> None:
        if recording is None and archive is None:
            raise ValueError("a dashboard needs a recording, an archive or both")
        step = max(1, round(decimate_to_hz / viewer_hz))
        self._lanes = [_Lane(rec, span, n, rec is archive)
                       for rec, span, n in ((recording, batch_s, step),
                                            (archive, archive_batch_s, 1))
                       if rec is not None]
        #: the viewers' lane, dropped when a viewer is lost while the archive goes on
        self._viewer_lane = self._lanes[0] if recording is not None else None
        self.estimate = estimate
        self.model_curves = dict(model_curves or {})
        self.progress = progress or Progress()
        self.decimate_to_hz = decimate_to_hz
        self.batch_s = batch_s
        self.window_s = window_s
        self.gravity_tau_s = gravity_tau_s
        self.estimate_every_s = estimate_every_s
        self.stats = DashboardStats()
        self.warnings: list[str] = []
        self._on_close = on_close
        self._viewer_lost = viewer_lost
        self._link_lag = link_lag
        self._wall_clock = wall_clock
        self._stop_when_lost = stop_when_lost
        self._lost_warned = False
        self._stalled: set[int] = set()  # id() of streams whose link stopped taking data
        self._stopped = False
        self._closed = False
        self._postures: list[str] = list(dict.fromkeys(
            [*postures, *(t.posture for t in self.progress.trials), *self.model_curves]))
        self._sensors: dict[str, SensorState] = {}
        self._card = CardState(total=self.progress.total, done=self.progress.done)
        self._trial: Event | None = None
        self._phase_start_s = 0.0
        self._in_hold = False
        self._hold_start_s = 0.0
        self._last_estimate_s = -math.inf
        self._live: dict[str, float] = {}  # location -> |STHT| of the hold so far
        self._now_s = 0.0
        #: posture -> location -> frequency_hz -> [|STHT| of each completed hold]
        self._curves = PostureCurves()
        self._pending_hold: dict[str, float] = {}
        self._health: dict[str, Health] = {}
        #: entity path -> (the last text logged there, when, s)
        self._texts: dict[str, tuple[str, float]] = {}
        self._t0_ns = t0_ns  # clock time of the session's start: the timeline's zero
        grid = sorted({t.frequency_hz for t in self.progress.trials}) or sorted(
            {float(f) for m in self.model_curves.values() for f in m[0]})
        self._plot = CurvePlot(bp.RUNNING, self._log, grid)
        self._accel_ranges: dict[str, float] = {}  # group -> half-range the viewers show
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
        self._at(0.0)  # on the timeline from the start: the viewers query it at a time
        self._send_blueprint()
        series_styles(self._log)
        first = next(iter(self.progress.upcoming(None)), None)
        self._card = replace(self._card, next_trial=first,
                             next_number=self.progress.number(first.trial_id) if first else None,
                             session_left_s=self.progress.left_s(None, "", 0.0))
        self._log_card()
        posture = first.posture if first is not None else next(iter(self._postures), None)
        if posture is not None:
            self._draw_curve(posture)

    def _at(self, t_s: float) -> None:
        for lane in self._lanes:
            lane.rec.set_time(bp.TIMELINE, duration=t_s)

    def _log(self, path: str, archetype: Any, *, static: bool = False,
             archive_only: bool = False) -> None:
        for lane in self._lanes:
            if lane.archive or not archive_only:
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

    def _send_blueprint(self, lanes: Sequence[_Lane] | None = None) -> None:
        blueprint = bp.live_blueprint(self._postures, window_s=self.window_s,
                                      accel_ranges=self._accel_ranges or None)
        for lane in self._lanes if lanes is None else lanes:
            lane.rec.send_blueprint(blueprint)

    def _scale_accel(self, ev: Event) -> None:
        """Fit the viewers' acceleration axes to the trial announced by ``ev``: the plate's
        expected peak, (2 pi f)^2 times the amplitude, and the head's through the model.

        Only the viewers get the new layout (it resets what an operator rearranged, once a
        trial); a saved .rrd keeps the first one, whose axes fit the data at any cursor.
        """
        extra = ev.extra or {}
        f, amp_mm = extra.get("motor_hz", ev.frequency_hz), extra.get("amplitude_mm")
        if self._viewer_lane is None or not isinstance(f, (int, float)) \
                or not isinstance(amp_mm, (int, float)):
            return
        plate = (2 * math.pi * float(f)) ** 2 * float(amp_mm) * 1e-3
        gain = self._model_here() or 1.0
        ranges = {"base": bp.accel_range(plate), "head": bp.accel_range(plate * max(1.0, gain))}
        if ranges != self._accel_ranges:
            self._accel_ranges = ranges
            self._send_blueprint([self._viewer_lane])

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
        """Send what is buffered, flush (bounded wait) and detach from the sinks.

        A stream whose link stopped taking data is neither flushed nor disconnected: both
        would wait for it without end.
        """
        if self._closed:
            return
        self._closed = True
        if not self._stopped:
            for lane in self._lanes:
                for placement in list(lane.out_t):
                    self._guard(self._send, lane, placement)

            for lane in self._lanes:
                if id(lane.rec) in self._stalled:
                    continue
                try:
                    lane.rec.flush(timeout_sec=CLOSE_FLUSH_S)
                except Exception as exc:  # its link takes nothing: disconnecting would hang
                    self._stalled.add(id(lane.rec))
                    if not self._lost_warned:  # a lost viewer was already reported
                        self._guard(_raise, exc)
                    continue
                self._guard(lane.rec.disconnect)
        if self._on_close is not None:
            self._guard(self._on_close)
        if self._stalled:
            # Rerun flushes every stream at exit, without end for one whose link hangs; what
            # must be kept (the .rrd file) was flushed and disconnected above.
            self._guard(rr.unregister_shutdown)

    # -- samples ----------------------------------------------------------------------

    def _on_batch(self, batch: SampleBatch) -> None:
        cols = batch.columns
        n = len(batch)
        if n == 0 or not all(k in cols for k in ("ax", "ay", "az")):
            return
        self.stats.samples_in += n
        s = self._sensors.setdefault(batch.placement, SensorState())
        t = (batch.t_ns - self._t0_ns).astype(np.float64) * 1e-9
        a = np.stack([cols["ax"], cols["ay"], cols["az"]], axis=1).astype(np.float64)
        taken = s.take(t, a, self.decimate_to_hz, self.gravity_tau_s)
        if taken is None:
            return
        td, vert = taken
        self.stats.samples_out += int(td.shape[0])
        for lane in self._lanes:
            out_t = lane.out_t.setdefault(batch.placement, [])
            if lane.step == 1:
                out_t.append(td)
                lane.out_v.setdefault(batch.placement, []).append(vert)
            else:  # every step-th sample, counted across batches
                seen = lane.seen.get(batch.placement, 0)
                first = (-seen) % lane.step
                lane.seen[batch.placement] = seen + td.shape[0]
                out_t.append(td[first::lane.step])
                lane.out_v.setdefault(batch.placement, []).append(vert[first::lane.step])
            if out_t[-1].size and out_t[-1][-1] - out_t[0][0] >= lane.batch_s:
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
            self._guard(self._log_card)

    def _send(self, lane: _Lane, placement: str) -> None:
        out_t, out_v = lane.out_t.get(placement), lane.out_v.get(placement)
        if not out_t or not out_v:
            return
        t = np.concatenate(out_t)
        v = np.concatenate(out_v)
        out_t.clear()
        out_v.clear()
        if not t.size:
            return
        lane.rec.send_columns(
            bp.accel_path(placement),
            indexes=[rr.TimeColumn(bp.TIMELINE, duration=t)],
            columns=rr.Scalars.columns(scalars=v),
        )
        self.stats.sends += 1

    # -- STHT -------------------------------------------------------------------------

    def _model_here(self) -> float | None:
        ev = self._trial
        if ev is None or ev.posture is None or ev.frequency_hz is None:
            return None
        return model_at(self.model_curves.get(ev.posture), float(ev.frequency_hz))

    def _compute(self) -> dict[str, float]:
        """|STHT| of the hold so far (``daq.live.hold.hold_stht``)."""
        trial = self._trial
        if self.estimate is None or trial is None or not trial.frequency_hz:
            return {}
        out = hold_stht(self._sensors, self.estimate, float(trial.frequency_hz))
        if out is None:
            return {}
        self.stats.estimates += 1
        return out

    def _estimate_live(self) -> None:
        self._live = self._compute()
        if not self._live:
            return
        self._at(self._now_s)
        for loc, v in self._live.items():
            self._log(f"{bp.STHT_LIVE}/{loc}", rr.Scalars(v))
        model = self._model_here()
        if model is not None:
            self._log(f"{bp.STHT_LIVE}/model", rr.Scalars(model))
        ev = self._trial
        if ev is not None and ev.posture is not None and "head" in self._live:
            self._draw_curve(ev.posture, LivePoint(float(ev.frequency_hz or 0.0),
                                                   self._live["head"], model))

    def _finish_hold(self, ev: Event) -> None:
        self._live = self._compute()
        self._pending_hold = dict(self._live)
        self._at(self._sec(ev.t_ns))
        for loc, v in self._live.items():
            self._log(f"{bp.STHT_TRIAL}/{loc}", rr.Scalars(v))

    def _add_to_curve(self, ev: Event) -> None:
        if not self._pending_hold or ev.posture is None or ev.frequency_hz is None:
            return
        self._curves.add(ev.posture, float(ev.frequency_hz), self._pending_hold)
        self._pending_hold = {}
        if ev.posture not in self._postures:
            self._postures.append(ev.posture)
        self._at(self._sec(ev.t_ns))
        self._log_posture_curve(ev.posture)
        self._draw_curve(ev.posture)

    def _log_posture_curve(self, posture: str) -> None:
        """The posture's curve so far, at ``CURVES/<posture>/<location>`` (points in data
        units: Hz, |STHT|), for whoever browses the recording."""
        for loc, (f, v) in self._curves.measured(posture).items():
            self._log(f"{bp.curve_path(posture)}/{loc}",
                      rr.Points2D(np.column_stack([f, v]), colors=bp.COLORS[loc]))

    def _draw_curve(self, posture: str, live: LivePoint | None = None) -> None:
        """The running posture's plot: measured points, the model line, this hold."""
        self._plot.draw(f"posture {posture}", self._curves.measured(posture),
                        self.model_curves.get(posture), live)

    # -- events and health ------------------------------------------------------------

    def _on_event(self, ev: Event) -> None:
        t_s = self._sec(ev.t_ns)
        self._now_s = max(self._now_s, t_s)
        self._guard(self._log_event, ev)
        if ev.kind in TRIAL_KINDS:
            self._at(t_s)
            self._trial = ev
            self._phase_start_s = t_s
            if ev.kind == EventKind.PROMPT:
                self._live, self._pending_hold = {}, {}
                self._guard(self._scale_accel, ev)
                if ev.posture is not None:  # this posture's curve, without the last hold's point
                    # the frame again too: a late viewer gets the newest data first
                    self._plot.forget()
                    self._guard(self._draw_curve, ev.posture)
            elif ev.kind == EventKind.HOLD_START:
                self._in_hold = True
                self._live = {}
                self._last_estimate_s = t_s
                self._hold_start_s = t_s
                for s in self._sensors.values():
                    s.hold_t.clear()
                    s.hold_v.clear()
                # a new line per hold, not one joined across the session
                for loc in (*bp.LOCATIONS, "model"):
                    self._guard(self._log, f"{bp.STHT_LIVE}/{loc}", rr.Clear(recursive=False))
            elif ev.kind == EventKind.HOLD_END and self._in_hold:
                self._in_hold = False
                self._guard(self._finish_hold, ev)
            elif ev.kind == EventKind.TRIAL_END:
                self._in_hold = False
                if ev.outcome in (None, Outcome.COMPLETED, Outcome.SKIPPED):
                    self.progress.finish(ev.trial_id)
                if ev.outcome in (None, Outcome.COMPLETED):
                    self._guard(self._add_to_curve, ev)
                self._pending_hold = {}
            self._guard(self._log_phase, ev)
            self._card = card_for(self._card, self.progress, ev)
            self._guard(self._log_card)
        elif ev.kind == EventKind.EXPOSURE:
            self._guard(self._log_exposure, ev)
        elif ev.kind in (EventKind.PAUSE, EventKind.RESUME, EventKind.SESSION_END):
            self._card = replace(
                self._card, paused=(ev.message or "paused") if ev.kind == EventKind.PAUSE else "",
                ended=(ev.outcome or "ended") if ev.kind == EventKind.SESSION_END else "")
            self._guard(self._log_card)
        elif ev.kind == EventKind.SKIP and ev.trial_id and self._trial is not None \
                and ev.trial_id != self._trial.trial_id:
            self.progress.finish(ev.trial_id)  # a trial skipped between trials

    def _log_event(self, ev: Event) -> None:
        line = bp.event_line(ev, self._sec(ev.t_ns))
        if line is None:
            return
        self._at(self._sec(ev.t_ns))
        text, warn = line
        level = rr.TextLogLevel.WARN if warn else rr.TextLogLevel.INFO
        self._log(bp.EVENTS, rr.TextLog(text, level=level))

    def _log_phase(self, ev: Event) -> None:
        self._at(self._sec(ev.t_ns))
        label = bp.trial_label(ev.posture, ev.frequency_hz, ev.repeat)
        state = "rest" if ev.kind == EventKind.REST else f"{label} {_PHASE_NAMES[ev.kind]}"
        self._log(bp.PHASE, rr.StateChange(state=state))

    def _card_now(self) -> CardState:
        """The card as it reads now: phase time left, session time left, STHT, clock."""
        c = self._card
        elapsed = self._now_s - self._phase_start_s
        first = self._trial is None
        left_in_phase = None if c.phase_left_s is None else max(0.0, c.phase_left_s - elapsed)
        stht = tuple((loc, self._live[loc]) for loc in bp.LOCATIONS if loc in self._live)
        return replace(
            c, phase_left_s=left_in_phase, in_phase_s=elapsed, done=self.progress.done,
            session_left_s=self.progress.left_s(
                None if first else c.trial_id, c.phase, left_in_phase or 0.0, c.phase_left_s),
            stht=stht if c.phase in ("hold_start", "hold_end", "trial_end") else (),
            model=self._model_here() if stht else None,
            clock_s=self._wall_clock() if self._wall_clock is not None else None,
            link_lag_s=self.link_lag_s())

    def _log_card(self) -> None:
        self._at(self._now_s)
        self._log_text(bp.TRIAL, trial_card(self._card_now()))

    def _log_exposure(self, ev: Event) -> None:
        self._at(self._sec(ev.t_ns))
        for path, value in bp.exposure_values(ev).items():
            self._log(path, rr.Scalars(value))

    # -- how current the viewers are ----------------------------------------------------

    def link_lag_s(self) -> float | None:
        """How far behind the viewers' link is, s; None without viewers or a probe."""
        if self._link_lag is None or self._viewer_lane is None:
            return None
        return self._link_lag()

    def freshness(self) -> tuple[str, bool] | None:
        """A line for the operator's terminal, and whether it is a warning; None when no
        viewer is fed. The dashboard's trial card shows the clock time of its data: when the
        view is current it reads the time printed here."""
        if self._viewer_lane is None and not self._lost_warned:
            return None
        now = time.strftime("%H:%M:%S", time.localtime(
            self._wall_clock() if self._wall_clock is not None else time.time()))
        if self._viewer_lane is None or self._stopped:
            why = self.warnings[-1] if self.warnings else "the viewer was lost"
            return f"live view stopped: {why}", True
        lag = self.link_lag_s()
        if lag is not None and lag >= 5.0:
            return f"LIVE VIEW {lag:.0f} s BEHIND: viewer takes no data (dropped at " \
                   f"{STALL_S:.0f} s)", True
        link = "" if lag is None else f"link {lag:.1f} s · "
        # short enough for an 80-column terminal inside the panel's border
        return f"live view: {link}card should read {now} (older: view behind)", False

    def _check_viewer(self) -> None:
        msg = self._viewer_lost() if self._viewer_lost is not None else None
        lag = self.link_lag_s()
        stalled = msg is None and lag is not None and lag >= STALL_S
        if stalled:
            msg = f"the live viewer has taken no data for {lag:.0f} s"
        if msg is None or self._lost_warned:
            return
        self._lost_warned = True
        viewer = self._viewer_lane.rec if self._viewer_lane is not None else None
        if stalled and viewer is not None:
            self._stalled.add(id(viewer))  # never flush or disconnect it: both would hang
        if self._stop_when_lost:
            # Nothing else to write to: stop rather than buffer for a viewer that is gone.
            msg += "; live dashboard stopped, the session goes on"
            self._stopped = True
            for lane in self._lanes:
                if id(lane.rec) not in self._stalled:
                    self._guard(lane.rec.disconnect)
        elif self._viewer_lane is not None and len(self._lanes) > 1:
            # Stop sending to the viewers (their client would buffer without end); the
            # archive has its own stream and keeps everything.
            msg += "; live view stopped, the session and its .rrd file go on"
            if not stalled:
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
        if not self._in_hold:
            # Keep "time left" (and the clock) moving between holds too.
            self._guard(self._log_card)

    def _log_health(self, h: Health) -> None:
        self._at(self._sec(h.t_ns))
        base = f"{bp.HEALTH}/{h.placement}"
        # no panel plots these: a viewer is spared them, the .rrd keeps them for browsing
        self._log(f"{base}/delivered_hz", rr.Scalars(h.delivered_hz), archive_only=True)
        self._log(f"{base}/drops", rr.Scalars(float(h.suspected_drops)), archive_only=True)
        if h.battery_v is not None:
            self._log(f"{base}/battery_v", rr.Scalars(h.battery_v), archive_only=True)
        self._log_text(f"{bp.HEALTH}/summary", health_table(self._health))


def _raise(exc: Exception) -> None:
    raise exc
