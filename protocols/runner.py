"""The runner: executes a plan against a rig, publishing everything on a ``Bus``.

An explicit state machine (``protocols.states``) driven by one loop on an injected clock:
every ``tick_s`` of session time it polls the rig, publishes every item, reads the operator's
commands (which act at once, at the next tick) and advances the current state. Three small
machines with a deadline and a step do the waiting: the frequency lock (``protocols.lock``),
the exposure gate (``protocols.exposure``) and sensor recovery (``protocols.recovery``). Trial flow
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
from datetime import UTC, datetime
from typing import Any

import numpy as np

from daq.clock import Clock
from daq.events import EventKind, Outcome
from daq.stream import Bus, Event, SampleBatch
from protocols.definition import Plan, ProtocolDefinition, Trial
from protocols.exciter import Exciter
from protocols.exposure import ExposureGate, ExposureGuard
from protocols.interfaces import (
    COMMAND_KINDS,
    Command,
    Operator,
    Question,
    RigLike,
    RunResult,
    RunStatus,
    TrialOutcome,
)
from protocols.lock import FrequencyLock, LockState, lock_window_s
from protocols.recovery import RecoveryStep, SensorRecovery
from protocols.states import IN_TRIAL, TRANSITIONS, VIBRATING, IllegalTransitionError, S, State
from protocols.watchdog import Fault, Watchdog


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
        self.auto_redo, self.reconnect_timeout_s = auto_redo, reconnect_timeout_s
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
        self.gate = ExposureGate(self.guard)
        self._lock: FrequencyLock | None = None  #: while the plate is brought to frequency
        self._recovery: SensorRecovery | None = None  #: while failed sensors are brought back
        self._measured_hz: float | None = None
        self._guard_attempt: tuple[str, int] | None = None  # the attempt the guard's share is of
        self._next_health_ns = 0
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
        if st in VIBRATING:
            deadlines += [self._phase_end_ns, self.gate.deadline_ns]
        elif st == S.RESTING:
            deadlines.append(self._phase_end_ns)
        elif st == S.PROMPTING and self._lock is not None:
            deadlines.append(self._lock.deadline_ns)
        elif st == S.PAUSED and self._recovery is not None:
            deadlines.append(self._recovery.deadline_ns)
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
        if b.placement == self.plate and self._lock is not None:
            self._lock.add(b.t_ns, np.stack([cols["ax"], cols["ay"], cols["az"]]))
        if b.placement == self.seat:  # every second of it, whatever the state: for safety
            self._guard_add(b)

    def _guard_add(self, b: SampleBatch) -> None:
        cols = b.columns
        if all(k in cols for k in ("ax", "ay", "az")):
            self.guard.add(b.t_ns, cols["ax"], cols["ay"], cols["az"])

    def _advance(self, now: int) -> None:
        self._guard_exposure(now)
        if self.state in VIBRATING:
            faults = self.watchdog.check(now)
            if faults:
                self._sensor_fault(faults, now)
        if self._question is not None:
            return
        if self.state == S.PROMPTING and self._lock is not None:
            self._try_lock(self._lock, now)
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
        elif self.state == S.PAUSED and self._recovery is not None:
            self._recover(self._recovery, now)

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
                          settle_s=t.settle_s, duration_s=lock_window_s(t.frequency_hz))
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
        if self.gate.blocks_start():
            self.gate.read_now()  # no plate at the limit: the reading pauses and asks
            self._guard_exposure(self.clock.now_ns())
            return
        self.exciter.start()
        self._lock = FrequencyLock(self._t.frequency_hz, self.protocol.frequency_tolerance_hz,
                                   self.protocol.lock_timeout_s, self.clock.now_ns())

    def _try_lock(self, lock: FrequencyLock, now: int) -> None:
        step = lock.step(now)
        f_meas = step.measured_hz
        if step.state == LockState.LOCKED:
            assert f_meas is not None
            self._lock = None
            self._measured_hz = f_meas
            self._goto(S.SETTLING)
            self._trial_event(EventKind.SETTLE, message=f"frequency lock: plate at {f_meas:.3f} Hz",
                              measured_hz=round(f_meas, 4), duration_s=self._t.settle_s)
            self.watchdog.arm(now)
            self._phase_end_ns = now + self._ns(self._t.settle_s)
            return
        if step.state == LockState.WAITING:
            return
        got = "no drive on the plate" if f_meas is None else f"plate at {f_meas:.2f} Hz"
        reason = (f"frequency lock failed: {got}, scheduled {self._t.frequency_hz:g} Hz "
                  f"(tolerance {lock.tolerance_hz:g} Hz)")
        self._trial_event(EventKind.WARNING, message=reason)
        self.exciter.stop()
        self._lock = None

        def retry() -> None:
            self.exciter.set_frequency(self._t.frequency_hz)
            self._start_vibration()

        self._ask(f"{reason}. Retry (y) or skip (s)?", False, retry, lambda: self._skip(reason))

    def _end_vibration(self) -> None:
        self.exciter.stop()
        self._lock = None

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
        if self.state in VIBRATING:
            self._end_vibration()
        self.exciter.stop()
        self._lock = None
        self._trial_event(EventKind.SKIP, message=reason)
        self._end_trial(Outcome.SKIPPED, reason)
        self._rest_or_next()

    def _interrupt(self, outcome: str, reason: str) -> None:
        """End the trial in progress as ``outcome`` and queue it again."""
        if self.state in VIBRATING:
            self._end_vibration()
        self.exciter.stop()
        self._lock = None
        self._end_trial(outcome, reason)
        self._queue.appendleft(self._t)

    def _pause(self, reason: str) -> None:
        if self.state == S.RESTING:
            self._paused_left_ns = max(0, self._phase_end_ns - self.clock.now_ns())
            self._resume_to = S.RESTING
        else:
            if self.state in IN_TRIAL:
                # Every prompt gets its trial_end, so the file shows each attempt whole.
                self._question = None
                self._interrupt(Outcome.ABORTED, reason)
            self._resume_to = S.PROMPTING
        self._goto(S.PAUSED)
        self._trial_event(EventKind.PAUSE, message=reason)

    def _resume(self) -> None:
        if self.state != S.PAUSED:
            return
        self._recovery = None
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
        if self.state in IN_TRIAL and self._trial is not None:
            if self.state in VIBRATING:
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
        gate = self.gate.step(now)
        if gate is None:
            return
        r = gate.reading
        self.status.exposure = r
        # a trial's event while it runs; between trials the session's, not the last trial's
        ev = self._trial_event if self.state in IN_TRIAL else self._event
        ev(EventKind.EXPOSURE, **r.as_extra())
        if gate.warn:
            ev(EventKind.WARNING, message=(
                f"exposure: VDV {r.vdv_total_m_s175:.1f} m/s^1.75 reached the action value "
                f"{r.action_m_s175:g}"))
        if gate.stop and self.state != S.PAUSED:
            reason = (f"exposure limit: VDV {r.vdv_total_m_s175:.1f} m/s^1.75 >= "
                      f"{r.limit_m_s175:g}")
            self._pause(reason)

            def override() -> None:
                self.gate.override()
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
        self._recovery = SensorRecovery(faults, now, self.reconnect_timeout_s)

    def _reconnect(self, placement: str) -> None:
        try:
            self.rig.reconnect(placement)
        except Exception as exc:  # a failed attempt is retried; the operator sees why
            self.status.messages.append(f"reconnect {placement}: {exc}")
            del self.status.messages[:-5]

    def _recover(self, recovery: SensorRecovery, now: int) -> None:
        step = recovery.step(now, lambda: self.watchdog.check(now))
        if step == RecoveryStep.RECOVERED:
            self._recovery = None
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
        elif step == RecoveryStep.TIMED_OUT:
            names = ", ".join(recovery.placements)
            self._ask(f"{names} did not come back. Keep trying (y) or abort the session (n)?",
                      False, lambda: recovery.keep_trying(self.clock.now_ns()),
                      lambda: self._abort(f"sensor lost: {names}"))
        elif step == RecoveryStep.RECONNECT:
            for placement in recovery.placements:
                self._reconnect(placement)
            self.watchdog.arm(now)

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
        if st in IN_TRIAL:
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
                self._recovery, self._question = None, None
            if not any(x.status == "planned" for x in self._queue) and st == S.RESTING:
                self._next_trial()

    def _cmd_redo(self) -> None:
        st = self.state
        if st in VIBRATING:
            self._trial_event(EventKind.REDO, message="redo requested by operator")
            self._interrupt(Outcome.INVALID, "redo requested by operator")
            self._next_trial()
        elif st == S.PROMPTING:
            self._trial_event(EventKind.REDO, message="prompt repeated")
            self._question = None
            self._interrupt(Outcome.ABORTED, "prompt repeated by operator")
            self._next_trial()
        elif st == S.PAUSED and self._question is not None and self._recovery is not None:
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
