"""The runner: executes a plan against a rig, publishing everything on a ``Bus``.

An explicit state machine (``State``, ``TRANSITIONS``) driven by one loop on an injected clock:
every ``tick_s`` of session time it polls the rig, publishes every item, reads the operator's
commands (which act at once, at the next tick) and advances the current state. Trial flow
(docs/contracts.md "Trial events"): ``prompt`` -> frequency lock -> ``settle`` -> ``hold_start``
-> ``hold_end`` -> ``trial_end`` -> ``rest``.

Outcomes: ``completed``; ``skipped`` (operator or per-posture limit); ``aborted`` (interrupted:
pause during vibration, exposure limit, session abort, Ctrl-C); ``invalid`` (a sensor failed
during the hold, or the operator asked for a redo). An interrupted or invalid trial is queued
again (a new attempt with the same trial id), so the session still ends with every trial done.
"""

from __future__ import annotations

import platform
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from enum import StrEnum
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from daq.clock import Clock
from daq.dsp.signals import drive_frequency, vertical_acceleration
from daq.events import EventKind, Outcome
from daq.stream import Bus, Event, Health, SampleBatch, StreamItem
from protocols.definition import Plan, ProtocolDefinition, Trial
from protocols.exciter import Exciter
from protocols.exposure import ExposureGuard, ExposureReading
from protocols.watchdog import Fault, Watchdog


class State(StrEnum):
    """Run states."""

    IDLE = "idle"
    PROMPTING = "prompting"  #: trial announced; waiting for the operator, then frequency lock
    SETTLING = "settling"  #: vibration on, subject in posture; settle time discarded
    HOLDING = "holding"  #: the steady window
    RESTING = "resting"
    PAUSED = "paused"
    DONE = "done"
    ABORTED = "aborted"


S = State
#: Allowed transitions; anything else is a bug and raises.
TRANSITIONS: dict[State, frozenset[State]] = {
    S.IDLE: frozenset({S.PROMPTING, S.DONE, S.ABORTED}),
    S.PROMPTING: frozenset({S.PROMPTING, S.SETTLING, S.RESTING, S.PAUSED, S.DONE, S.ABORTED}),
    S.SETTLING: frozenset({S.HOLDING, S.PROMPTING, S.RESTING, S.PAUSED, S.DONE, S.ABORTED}),
    S.HOLDING: frozenset({S.PROMPTING, S.RESTING, S.PAUSED, S.DONE, S.ABORTED}),
    S.RESTING: frozenset({S.PROMPTING, S.PAUSED, S.DONE, S.ABORTED}),
    S.PAUSED: frozenset({S.PROMPTING, S.RESTING, S.DONE, S.ABORTED}),
    S.DONE: frozenset(),
    S.ABORTED: frozenset(),
}
_IN_TRIAL = (S.PROMPTING, S.SETTLING, S.HOLDING)
_VIBRATING = (S.SETTLING, S.HOLDING)


class IllegalTransitionError(RuntimeError):
    """The runner tried a transition that ``TRANSITIONS`` does not allow."""


@dataclass(frozen=True)
class Command:
    """An operator command: pause, resume, skip, redo, note, abort, yes, no."""

    kind: str
    text: str = ""


COMMAND_KINDS = ("pause", "resume", "skip", "redo", "note", "abort", "yes", "no")


@dataclass(frozen=True)
class Question:
    """Something the operator must answer (``yes``/``no``); ``auto`` is what ``--yes`` says."""

    text: str
    auto: bool
    on_yes: Callable[[], None] = field(repr=False)
    on_no: Callable[[], None] = field(repr=False)


@dataclass
class RunStatus:
    """What the operator interface shows, refreshed every tick."""

    t_ns: int = 0
    state: State = S.IDLE
    trial: Trial | None = None
    attempt: int = 0
    done: int = 0
    total: int = 0
    countdown_s: float = 0.0
    question: str = ""
    auto_answer: bool = True
    exposure: ExposureReading | None = None
    health: dict[str, Health] = field(default_factory=dict)
    messages: list[str] = field(default_factory=list)


class Operator(Protocol):
    """An operator interface: fed the status, gives back commands (never blocks)."""

    def update(self, status: RunStatus) -> None:
        """Show ``status``."""
        ...

    def commands(self) -> list[Command]:
        """Commands given since the last call."""
        ...

    def close(self) -> None:
        """Give the terminal back (the run is over)."""
        ...


class RigLike(Protocol):
    """What the runner needs of ``daq.rig.Rig``."""

    def poll(self) -> list[StreamItem]:
        """What every sensor delivered since the last call (never blocks)."""
        ...

    def flush(self) -> list[StreamItem]:
        """Samples the sensors still hold back (at the end of the run)."""
        ...

    def health(self) -> list[Health]:
        """Health of each sensor."""
        ...

    def reconnect(self, placement: str) -> None:
        """Reopen the sensor at ``placement``; raises while it is gone."""
        ...


@dataclass(frozen=True)
class TrialOutcome:
    """How one attempt of a trial ended."""

    trial_id: str
    posture: str
    frequency_hz: float
    repeat: int
    attempt: int
    outcome: str
    reason: str
    measured_hz: float | None


@dataclass
class RunResult:
    """The end of a run."""

    state: State
    message: str
    outcomes: list[TrialOutcome]
    vdv_total_m_s175: float
    history: list[State]
    interrupted_by: str | None = None  #: the stop signal that ended it (``Ctrl-C``, ``SIGTERM``)

    def to_pandas(self) -> Any:
        """One row per trial attempt."""
        import pandas as pd

        return pd.DataFrame([asdict(o) for o in self.outcomes])

    @property
    def completed(self) -> list[str]:
        """Ids of the completed trials."""
        return [o.trial_id for o in self.outcomes if o.outcome == Outcome.COMPLETED]


class Runner:
    """Runs ``plan`` on ``rig``; see the module docstring for the flow.

    ``on_prompt(trial)`` is called when a trial is announced (the CLI uses it to put the
    simulated subject in the posture). ``tick_s`` is the poll period, s; ``max_tick_s`` (for a
    simulated clock) lets a step wait up to that long instead, s, but never past the next
    deadline of the state machine (phase end, lock check, exposure, reconnect), so
    the timing stays exact while the cost per poll is spread over more samples; a question
    to the operator is still polled every ``tick_s``. ``initial_vdv_m_s175`` carries the
    exposure of the trials of an interrupted session into a resumed one.
    """

    def __init__(self, protocol: ProtocolDefinition, plan: Plan, rig: RigLike, bus: Bus,
                 clock: Clock, exciter: Exciter, operator: Operator, *,
                 placements: Iterable[str] = (),
                 on_prompt: Callable[[Trial], None] | None = None, tick_s: float = 0.05,
                 max_tick_s: float | None = None, initial_vdv_m_s175: float = 0.0,
                 auto_redo: int = 1, reconnect_timeout_s: float = 60.0, plate: str = "plate",
                 seat: str = "seat", stop_requested: Callable[[], str | None] | None = None
                 ) -> None:
        self.protocol, self.plan, self.rig, self.bus, self.clock = protocol, plan, rig, bus, clock
        self.exciter, self.operator, self.on_prompt = exciter, operator, on_prompt
        self.stop_requested = stop_requested or (lambda: None)
        self.tick_s = tick_s
        self.max_tick_s = max_tick_s
        self.plate, self.seat = plate, seat
        self.auto_redo, self.reconnect_timeout_ns = auto_redo, int(reconnect_timeout_s * 1e9)
        pl = tuple(placements) or ("forehead", "backhead", "seat", "plate")
        self.watchdog = Watchdog(pl)
        self.guard = ExposureGuard(protocol.exposure.action_vdv_m_s175,
                                   protocol.exposure.limit_vdv_m_s175, initial_vdv_m_s175)
        self.state = S.IDLE
        self.history: list[State] = [S.IDLE]
        self.status = RunStatus(total=sum(t.status == "planned" for t in plan.trials))
        self.outcomes: list[TrialOutcome] = []
        self._queue: deque[Trial] = deque(plan.trials)
        self._trial: Trial | None = None
        self._prev: TrialOutcome | None = None
        self._attempts: dict[str, int] = {}
        self._auto_redos: dict[str, int] = {}
        self._question: Question | None = None
        self._phase_end_ns = 0
        self._paused_left_ns = 0
        self._resume_to: State = S.PROMPTING
        self._locking = False
        self._lock_since_ns = 0
        self._next_lock_ns = 0
        self._measured_hz: float | None = None
        self._guard_attempt: tuple[str, int] | None = None  # the attempt the guard's share is of
        self._plate_buf: list[tuple[NDArray[np.int64], NDArray[np.float32]]] = []
        self._next_health_ns = 0
        self._next_exposure_ns = 0
        self._warned_action = False
        self._overridden = False
        self._recovering: list[Fault] = []
        self._recover_since_ns = 0
        self._reconnected = False
        self._next_reconnect_ns = 0
        self._message = ""
        self.interrupted_by: str | None = None  #: the stop signal that ended the run

    # -- the loop ---------------------------------------------------------------------------

    def run(self) -> RunResult:
        """Run to the end (done or aborted).

        A stop signal (``stop_requested()`` names it, checked at every tick) aborts cleanly:
        "interrupted by Ctrl-C" (or SIGTERM, SIGHUP). A ``KeyboardInterrupt`` (a caller that
        left Python's default Ctrl-C handler in place) takes the same path.
        """
        try:
            self._event(EventKind.SESSION_START, message=f"{self.plan.protocol}: "
                        f"{self.status.total} trials for {self.plan.subject}")
            self._next_trial()
            while self.state not in (S.DONE, S.ABORTED):
                stop = self.stop_requested()
                if stop is not None:
                    self._abort(f"interrupted by {stop}")
                    self.interrupted_by = stop
                    break
                self.step()
        except KeyboardInterrupt as exc:
            self.interrupted_by = str(exc) or "Ctrl-C"
            self._abort(f"interrupted by {self.interrupted_by}")
        finally:
            self.exciter.stop()
        for item in self.rig.flush():  # the samples a sensor still held back belong in the file
            self.bus.publish(item)
            if isinstance(item, SampleBatch) and len(item) and item.placement == self.seat:
                self._guard_add(item)
        # the guard's last word, with every seat sample counted (what a resume carries over),
        # then the end of the session: the last event of the file
        self._event(EventKind.EXPOSURE, **self.guard.reading().as_extra())
        self._event(EventKind.SESSION_END, message=self._message,
                    outcome=Outcome.COMPLETED if self.state == S.DONE else Outcome.ABORTED)
        return RunResult(self.state, self._message, self.outcomes,
                         self.guard.reading().vdv_total_m_s175, self.history,
                         self.interrupted_by)

    def step(self) -> None:
        """One tick: wait, poll and publish, take commands, advance the state."""
        wait_ns = self._wait_ns(self.clock.now_ns())
        self.clock.sleep_ns(wait_ns)  # whole nanoseconds: a step lands exactly on its deadline
        now = self.clock.now_ns()
        for item in self.rig.poll():
            self.bus.publish(item)
            if isinstance(item, SampleBatch) and len(item):
                self._on_batch(item, now)
        if now >= self._next_health_ns:
            self._next_health_ns = now + 1_000_000_000
            for h in self.rig.health():
                self.bus.publish(h)
                self.watchdog.health(h)
                self.status.health[h.placement] = h
        for cmd in self.operator.commands():
            self.command(cmd)
            if self.state in (S.DONE, S.ABORTED):
                return
        self._advance(self.clock.now_ns())
        self._show()

    def _wait_ns(self, now: int) -> int:
        """How long the next step waits, ns: ``tick_s``, or up to ``max_tick_s`` to a deadline."""
        tick = self._ns(self.tick_s)
        if (self.max_tick_s is None or self.max_tick_s <= self.tick_s
                or self._question is not None):
            return tick
        st = self.state
        # Health is not a deadline: it goes out at the first step a second after the last one,
        # and a grid of its own, out of phase with the exposure's, would double the steps.
        deadlines: list[int] = []
        if st in _VIBRATING:
            deadlines += [self._phase_end_ns, self._next_exposure_ns]
        elif st == S.RESTING:
            deadlines.append(self._phase_end_ns)
        elif st == S.PROMPTING and self._locking:
            deadlines.append(self._next_lock_ns)
        elif st == S.PAUSED and self._recovering:
            deadlines.append(self._next_reconnect_ns)
        else:
            return tick  # waiting for the operator: commands are read every tick
        ahead = [d - now for d in deadlines if d > now]
        return min([self._ns(self.max_tick_s), *ahead])

    def _show(self) -> None:
        st = self.status
        st.t_ns, st.state, st.trial = self.clock.now_ns(), self.state, self._trial
        st.attempt = self._attempts.get(self._trial.trial_id, 0) if self._trial else 0
        st.countdown_s = max(0.0, (self._phase_end_ns - st.t_ns) / 1e9) \
            if self.state in (S.SETTLING, S.HOLDING, S.RESTING) else 0.0
        st.question = self._question.text if self._question else ""
        st.auto_answer = self._question.auto if self._question else True
        self.operator.update(st)

    def _on_batch(self, b: SampleBatch, now: int) -> None:
        self.watchdog.samples(b.placement, int(b.t_ns[-1]), now)
        cols = b.columns
        if not all(k in cols for k in ("ax", "ay", "az")):
            return
        if b.placement == self.plate and self._locking:
            self._plate_buf.append((b.t_ns, np.stack([cols["ax"], cols["ay"], cols["az"]])))
        if b.placement == self.seat:  # every second of it, whatever the state: for safety
            self._guard_add(b)

    def _guard_add(self, b: SampleBatch) -> None:
        cols = b.columns
        if all(k in cols for k in ("ax", "ay", "az")):
            self.guard.add(b.t_ns, cols["ax"], cols["ay"], cols["az"])

    def _advance(self, now: int) -> None:
        self._guard_exposure(now)
        if self.state in _VIBRATING:
            faults = self.watchdog.check(now)
            if faults:
                self._sensor_fault(faults, now)
        if self._question is not None:
            return
        if self.state == S.PROMPTING and self._locking:
            self._try_lock(now)
        elif self.state == S.SETTLING and now >= self._phase_end_ns:
            self._goto(S.HOLDING)
            hold_s = self._t.hold_s - self._t.settle_s
            self._trial_event(EventKind.HOLD_START, duration_s=hold_s)
            self._phase_end_ns = now + self._ns(hold_s)
        elif self.state == S.HOLDING and now >= self._phase_end_ns:
            self._trial_event(EventKind.HOLD_END)
            self._end_vibration()
            self._end_trial(Outcome.COMPLETED, "")
            self._rest_or_next()
        elif self.state == S.RESTING and now >= self._phase_end_ns:
            self._next_trial()
        elif self.state == S.PAUSED and self._recovering:
            self._recover(now)

    # -- transitions ------------------------------------------------------------------------

    def _goto(self, new: State) -> None:
        if new not in TRANSITIONS[self.state]:
            raise IllegalTransitionError(f"{self.state} -> {new}")
        self.state = new
        self.history.append(new)

    @property
    def _t(self) -> Trial:
        assert self._trial is not None
        return self._trial

    @staticmethod
    def _ns(s: float) -> int:
        return round(s * 1e9)

    def _next_trial(self) -> None:
        while self._queue:
            t = self._queue.popleft()
            if t.status == "skipped":
                self._trial = t
                self._attempts[t.trial_id] = self._attempts.get(t.trial_id, 0) + 1
                self._trial_event(EventKind.SKIP, message=t.reason)
                self._end_trial(Outcome.SKIPPED, t.reason)
                continue
            self._start_trial(t)
            return
        self._finish()

    def _start_trial(self, t: Trial) -> None:
        self._trial = t
        self._attempts[t.trial_id] = self._attempts.get(t.trial_id, 0) + 1
        self.guard.begin()
        self._guard_attempt = (t.trial_id, self._attempts[t.trial_id])
        self._goto(S.PROMPTING)
        self._measured_hz = None
        posture = self.protocol.posture(t.posture)
        motor = f"set the motor to {t.frequency_hz:g} Hz ({self.protocol.amplitude_mm:g} mm)"
        self._trial_event(EventKind.PROMPT,
                          message=f"Tell the subject: {posture.instruction} Then {motor}.",
                          instruction=posture.instruction, motor_hz=t.frequency_hz,
                          amplitude_mm=self.protocol.amplitude_mm, hold_s=t.hold_s,
                          settle_s=t.settle_s, duration_s=self._lock_window_s())
        if self.on_prompt is not None:
            self.on_prompt(t)
        self.exciter.set_frequency(t.frequency_hz)
        q = (f"{t.confirm} " if t.confirm else "") + (
            f"Subject in posture {t.posture} and motor at {t.frequency_hz:g} Hz? (y to start"
            if self.exciter.manual else
            f"Subject in posture {t.posture}? (y to start the plate at {t.frequency_hz:g} Hz")
        q += f', s to skip)\nTell the subject: "{posture.instruction}"'
        no_reason = (self.protocol.posture(t.posture).limit_reason if t.confirm
                     else "declined by operator")
        self._ask(q, True, self._start_vibration, lambda: self._skip(no_reason))

    def _start_vibration(self) -> None:
        if self.guard.reading().action == "limit" and not self._overridden:
            self._next_exposure_ns = 0  # no plate at the limit: the reading pauses and asks
            self._guard_exposure(self.clock.now_ns())
            return
        self.exciter.start()
        now = self.clock.now_ns()
        self._locking, self._plate_buf = True, []
        self._lock_since_ns = now
        self._next_lock_ns = now + self._ns(self._lock_window_s())

    def _lock_window_s(self) -> float:
        return max(2.0, 3.0 / self._t.frequency_hz)

    def _try_lock(self, now: int) -> None:
        if now < self._next_lock_ns:
            return
        self._next_lock_ns = now + 500_000_000
        f_meas = self._measure_plate(now)
        tol = self.protocol.frequency_tolerance_hz
        if f_meas is not None and abs(f_meas - self._t.frequency_hz) <= tol:
            self._locking = False
            self._measured_hz = f_meas
            self._goto(S.SETTLING)
            self._trial_event(EventKind.SETTLE, message=f"frequency lock: plate at {f_meas:.3f} Hz",
                              measured_hz=round(f_meas, 4), duration_s=self._t.settle_s)
            self.watchdog.arm(now)
            self._phase_end_ns = now + self._ns(self._t.settle_s)
            return
        if now - self._lock_since_ns < self._ns(self.protocol.lock_timeout_s):
            return
        got = "no drive on the plate" if f_meas is None else f"plate at {f_meas:.2f} Hz"
        reason = (f"frequency lock failed: {got}, scheduled {self._t.frequency_hz:g} Hz "
                  f"(tolerance {tol:g} Hz)")
        self._trial_event(EventKind.WARNING, message=reason)
        self.exciter.stop()
        self._locking = False

        def retry() -> None:
            self.exciter.set_frequency(self._t.frequency_hz)
            self._start_vibration()

        self._ask(f"{reason}. Retry (y) or skip (s)?", False, retry, lambda: self._skip(reason))

    def _measure_plate(self, now: int) -> float | None:
        window_ns = self._ns(self._lock_window_s())
        buf = [(t, a) for t, a in self._plate_buf if t[-1] >= now - window_ns]
        self._plate_buf = buf
        if not buf:
            return None
        t = np.concatenate([b[0] for b in buf])
        a = np.concatenate([b[1] for b in buf], axis=1).astype(np.float64)
        keep = t >= now - window_ns
        t, a = t[keep], a[:, keep]
        if t.size < 64 or (t[-1] - t[0]) < 0.8 * window_ns:
            return None
        fs = (t.size - 1) / ((t[-1] - t[0]) * 1e-9)
        a_vert, _ = vertical_acceleration(a[0], a[1], a[2])
        if float(np.std(a_vert)) < 0.02:  # m/s²: a few LSB, i.e. the plate is not moving
            return None
        return drive_frequency(a_vert, fs)

    def _end_vibration(self) -> None:
        self.exciter.stop()
        self._locking = False

    def _end_trial(self, outcome: str, reason: str) -> None:
        t = self._t
        if self._guard_attempt == (t.trial_id, self._attempts.get(t.trial_id)):
            r = self.guard.end()  # an attempt that was prompted: its share of the dose
            self.status.exposure = r
            self._trial_event(EventKind.EXPOSURE, **r.as_extra())
        self._trial_event(EventKind.TRIAL_END, outcome=outcome, message=reason,
                          measured_hz=self._measured_hz)
        o = TrialOutcome(t.trial_id, t.posture, t.frequency_hz, t.repeat,
                         self._attempts.get(t.trial_id, 1), outcome, reason, self._measured_hz)
        self.outcomes.append(o)
        self._prev = o
        if outcome == Outcome.COMPLETED:
            self.status.done += 1
        self.status.messages.append(f"{t.trial_id}: {outcome}" + (f" ({reason})" if reason else ""))
        del self.status.messages[:-5]

    def _rest_or_next(self) -> None:
        if not any(t.status == "planned" for t in self._queue):
            self._next_trial()  # records the planned skips left, then finishes
            return
        self._goto(S.RESTING)
        rest_s = self._t.rest_s or self.protocol.rest_s
        self._phase_end_ns = self.clock.now_ns() + self._ns(rest_s)
        self._trial_event(EventKind.REST, message=f"rest {rest_s:g} s", rest_s=rest_s,
                          duration_s=rest_s)

    def _skip(self, reason: str) -> None:
        if self.state in _VIBRATING:
            self._end_vibration()
        self.exciter.stop()
        self._locking = False
        self._trial_event(EventKind.SKIP, message=reason)
        self._end_trial(Outcome.SKIPPED, reason)
        self._rest_or_next()

    def _interrupt(self, outcome: str, reason: str) -> None:
        """End the trial in progress as ``outcome`` and queue it again."""
        if self.state in _VIBRATING:
            self._end_vibration()
        self.exciter.stop()
        self._locking = False
        self._end_trial(outcome, reason)
        self._queue.appendleft(self._t)

    def _pause(self, reason: str) -> None:
        if self.state == S.RESTING:
            self._paused_left_ns = max(0, self._phase_end_ns - self.clock.now_ns())
            self._resume_to = S.RESTING
        else:
            if self.state in _IN_TRIAL:
                # Every prompt gets its trial_end, so the file shows each attempt whole.
                self._question = None
                self._interrupt(Outcome.ABORTED, reason)
            self._resume_to = S.PROMPTING
        self._goto(S.PAUSED)
        self._trial_event(EventKind.PAUSE, message=reason)

    def _resume(self) -> None:
        if self.state != S.PAUSED:
            return
        self._recovering = []
        self._question = None
        self._trial_event(EventKind.RESUME)
        if self._resume_to == S.RESTING:
            self._goto(S.RESTING)
            self._phase_end_ns = self.clock.now_ns() + self._paused_left_ns
        else:
            self._next_trial()

    def _abort(self, reason: str) -> None:
        if self.state in (S.DONE, S.ABORTED):
            return
        if self.state in _IN_TRIAL and self._trial is not None:
            if self.state in _VIBRATING:
                self._end_vibration()
            self._end_trial(Outcome.ABORTED, reason)
        self.exciter.stop()
        self._question = None
        self._trial_event(EventKind.ABORT, message=reason)
        self._goto(S.ABORTED)
        self._message = f"aborted: {reason}"

    def _finish(self) -> None:
        self._trial = None
        self._goto(S.DONE)
        self._message = (f"done: {self.status.done} of {self.status.total} trials completed, "
                         f"VDV {self.guard.reading().vdv_total_m_s175:.2f} m/s^1.75")

    # -- exposure and watchdog --------------------------------------------------------------

    def _guard_exposure(self, now: int) -> None:
        """A reading every second of the session, in every state (its events are the
        trial's while a trial runs); at the limit the run pauses, in a trial or between."""
        if now < self._next_exposure_ns:
            return
        self._next_exposure_ns = now + 1_000_000_000
        r = self.guard.reading()
        self.status.exposure = r
        # a trial's event while it runs; between trials the session's, not the last trial's
        ev = self._trial_event if self.state in _IN_TRIAL else self._event
        ev("exposure", **r.as_extra())
        if r.action != "ok" and not self._warned_action:
            self._warned_action = True
            ev("warning", message=(
                f"exposure: VDV {r.vdv_total_m_s175:.1f} m/s^1.75 reached the action value "
                f"{r.action_m_s175:g}"))
        if r.action == "limit" and not self._overridden and self.state != S.PAUSED:
            reason = (f"exposure limit: VDV {r.vdv_total_m_s175:.1f} m/s^1.75 >= "
                      f"{r.limit_m_s175:g}")
            self._pause(reason)

            def override() -> None:
                self._overridden = True
                self._event(EventKind.OVERRIDE, message=f"operator overrode the {reason}")
                self._resume()

            self._ask(f"{reason}. Override and go on (y) or abort the session (n)?", False,
                      override, lambda: self._abort(reason))

    def _sensor_fault(self, faults: list[Fault], now: int) -> None:
        reason = "; ".join(f.reason for f in faults)
        for f in faults:
            self._trial_event(EventKind.WARNING, message=f.reason, placement=f.placement)
        self._interrupt(Outcome.INVALID, reason)
        self._goto(S.PAUSED)
        self._resume_to = S.PROMPTING
        self._trial_event(EventKind.PAUSE, message=f"watchdog: {reason}")
        self._recovering = faults
        self._recover_since_ns = now
        self._reconnected = False
        self._next_reconnect_ns = now

    def _reconnect(self, placement: str) -> None:
        try:
            self.rig.reconnect(placement)
        except Exception as exc:  # a failed attempt is retried; the operator sees why
            self.status.messages.append(f"reconnect {placement}: {exc}")
            del self.status.messages[:-5]

    def _recover(self, now: int) -> None:
        if now < self._next_reconnect_ns:
            return
        # Healthy again once every sensor has delivered (and reported) since the reconnect.
        if self._reconnected and not self.watchdog.check(now):
            self._recovering = []
            self._trial_event(EventKind.WARNING, message="sensors recovered")
            t = self._queue[0]
            auto = self._auto_redos.get(t.trial_id, 0) < self.auto_redo

            def redo() -> None:
                self._auto_redos[t.trial_id] = self._auto_redos.get(t.trial_id, 0) + 1
                self._trial_event(EventKind.REDO, message="redo after sensor fault")
                self._resume()

            def skip() -> None:
                self._queue.popleft()
                self._trial = t
                self._trial_event(EventKind.RESUME)
                self._goto(S.PROMPTING)
                self._skip("sensor fault; redo declined")

            self._ask(f"Sensors are back. Redo {t.trial_id} (y) or skip it (n)?", auto, redo, skip)
            return
        if now - self._recover_since_ns > self.reconnect_timeout_ns:
            names = ", ".join(f.placement for f in self._recovering)
            self._ask(f"{names} did not come back. Keep trying (y) or abort the session (n)?",
                      False, self._keep_trying, lambda: self._abort(f"sensor lost: {names}"))
            return
        for f in self._recovering:
            self._reconnect(f.placement)
        self.watchdog.arm(now)
        self._reconnected = True
        self._next_reconnect_ns = now + 1_500_000_000

    def _keep_trying(self) -> None:
        self._recover_since_ns = self.clock.now_ns()
        self._reconnected = False

    # -- commands ---------------------------------------------------------------------------

    def _ask(self, text: str, auto: bool, on_yes: Callable[[], None],
             on_no: Callable[[], None]) -> None:
        self._question = Question(text, auto, on_yes, on_no)
        self._show()

    def command(self, cmd: Command) -> None:
        """Act on an operator command at once."""
        k, text = cmd.kind, cmd.text.strip()
        st = self.state
        if st in (S.DONE, S.ABORTED):
            return
        if k == "note":
            self._trial_event(EventKind.NOTE, message=text)
        elif k in ("yes", "no"):
            q, self._question = self._question, None
            if q is not None:
                (q.on_yes if k == "yes" else q.on_no)()
        elif k == "abort":
            self._abort(text or "aborted by operator")
        elif k == "pause":
            if st != S.PAUSED:
                self._pause(text or "paused by operator")
        elif k == "resume":
            self._resume()
        elif k == "skip":
            self._cmd_skip(text or "skipped by operator")
        elif k == "redo":
            self._cmd_redo()
        else:
            raise ValueError(f"unknown command {k!r} (one of {', '.join(COMMAND_KINDS)})")

    def _cmd_skip(self, reason: str) -> None:
        st = self.state
        if st in _IN_TRIAL:
            self._question = None
            self._skip(reason)
        elif (st == S.RESTING or st == S.PAUSED) and self._queue:
            # Between trials a skip is for the trial that comes next.
            t = self._queue.popleft()
            prev, self._trial = self._trial, t
            self._attempts[t.trial_id] = self._attempts.get(t.trial_id, 0) + 1
            self._trial_event(EventKind.SKIP, message=reason)
            self._end_trial(Outcome.SKIPPED, reason)
            self._trial = prev
            if st == S.PAUSED:
                self._recovering, self._question = [], None
            if not any(x.status == "planned" for x in self._queue) and st == S.RESTING:
                self._next_trial()

    def _cmd_redo(self) -> None:
        st = self.state
        if st in _VIBRATING:
            self._trial_event(EventKind.REDO, message="redo requested by operator")
            self._interrupt(Outcome.INVALID, "redo requested by operator")
            self._next_trial()
        elif st == S.PROMPTING:
            self._trial_event(EventKind.REDO, message="prompt repeated")
            self._question = None
            self._interrupt(Outcome.ABORTED, "prompt repeated by operator")
            self._next_trial()
        elif st == S.PAUSED and self._question is not None and self._recovering:
            self.command(Command("yes"))
        elif st == S.RESTING and self._prev is not None and self._prev.outcome != Outcome.COMPLETED:
            t = next(x for x in self.plan.trials if x.trial_id == self._prev.trial_id)
            self._queue.appendleft(t)
            self._trial_event(EventKind.REDO, message=f"{t.trial_id} queued again")
        else:
            self.status.messages.append("redo: nothing to redo (completed trials are kept)")

    # -- events -----------------------------------------------------------------------------

    def _event(self, kind: str, *, message: str = "", outcome: str | None = None,
               **extra: Any) -> None:
        self.bus.publish(Event(self.clock.now_ns(), kind, outcome=outcome, message=message,
                               extra=extra))

    def _trial_event(self, kind: str, *, message: str = "", outcome: str | None = None,
                     **extra: Any) -> None:
        t = self._trial
        if t is None:
            self._event(kind, message=message, outcome=outcome, **extra)
            return
        extra = {k: v for k, v in extra.items() if v is not None}
        extra["attempt"] = self._attempts.get(t.trial_id, 1)
        self.bus.publish(Event(self.clock.now_ns(), kind, t.trial_id, t.posture, t.frequency_hz,
                               t.repeat, outcome, message, extra))


def session_metadata(protocol: ProtocolDefinition, plan: Plan, *, session_id: str, operator: str,
                     notes: str, rig: dict[str, str], software: str,
                     simulation: dict[str, str] | None = None,
                     subject: dict[str, str] | None = None) -> dict[str, dict[str, str]]:
    """The metadata records written at the start of a session (docs/contracts.md).

    ``subject``: optional facts of the subject (``age_years``, ``mass_kg``, ``height_m``) beside
    the pseudonymous id; never a name.
    """
    md = {
        "session": {"session_id": session_id, "operator": operator, "notes": notes,
                    "start_wall_time": datetime.now(UTC).isoformat(timespec="seconds")},
        "subject": {**(subject or {}), "id": plan.subject},
        "rig": dict(rig),
        "protocol": {"name": protocol.name, "source": protocol.source, "text": protocol.text,
                     "order": protocol.order, "trials": str(len(plan.trials)),
                     "planned_s": f"{plan.total_s:g}"},
        "software": {"name": "wbv-lab", "version": software,
                     "python": platform.python_version()},
    }
    if simulation is not None:
        md["simulation"] = dict(simulation)
    return md
