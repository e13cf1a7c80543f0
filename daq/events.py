"""The event grammar of a session: the kinds of event, the outcomes, the event itself and
the trial record rebuilt from events. The runner writes these words, the reader, the live
dashboard and the analysis read them; this module is their one home (docs/contracts.md
"Trial events").

A trial attempt's events, in order: ``prompt`` -> ``settle`` -> ``hold_start`` -> ``hold_end``
-> ``trial_end`` (with its ``outcome``) -> ``rest``; operator actions and warnings may come
between. The session file's json schema of ``Event`` is generated from the dataclass
(``daq.session.schemas``), its ``kind`` and ``outcome`` from these enums.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any


class EventKind(StrEnum):
    """What an ``Event`` says happened."""

    SESSION_START = "session_start"
    SESSION_END = "session_end"  #: the last event of a complete file; its outcome: the run's
    PROMPT = "prompt"  #: a trial announced (its extra: the instruction, the plan's figures)
    SETTLE = "settle"  #: frequency locked; vibration on, settle time discarded
    HOLD_START = "hold_start"  #: the steady window starts
    HOLD_END = "hold_end"
    TRIAL_END = "trial_end"  #: the attempt's end, with its ``Outcome``
    REST = "rest"
    SKIP = "skip"
    REDO = "redo"
    ABORT = "abort"
    PAUSE = "pause"
    RESUME = "resume"
    NOTE = "note"
    WARNING = "warning"
    EXPOSURE = "exposure"  #: the exposure guard's reading (its extra: the VDV figures)
    OVERRIDE = "override"  #: the operator went on past the exposure action value


#: The phases of one trial attempt, in order.
TRIAL_KINDS = (EventKind.PROMPT, EventKind.SETTLE, EventKind.HOLD_START, EventKind.HOLD_END,
               EventKind.TRIAL_END, EventKind.REST)
#: Kinds an operator should notice (the live dashboard marks them).
WARN_KINDS = frozenset({EventKind.WARNING, EventKind.ABORT, EventKind.SKIP, EventKind.REDO,
                        EventKind.OVERRIDE})


class Outcome(StrEnum):
    """How a trial attempt ended (``trial_end``), or a session (``session_end``: completed or
    aborted)."""

    COMPLETED = "completed"
    SKIPPED = "skipped"  #: by the operator, or the posture's limit
    ABORTED = "aborted"  #: pause during vibration, exposure limit, session abort, Ctrl-C
    INVALID = "invalid"  #: a sensor failed during the hold, a redo, or data lost in the file


@dataclass(frozen=True)
class Event:
    """Something that happened in a session: a runner state change, an operator action."""

    t_ns: int
    kind: str = field(metadata={"enum": EventKind})  #: an ``EventKind``
    trial_id: str | None = None
    posture: str | None = None
    frequency_hz: float | None = None
    repeat: int | None = None
    #: an ``Outcome``: of the attempt (trial_end), of the session (session_end)
    outcome: str | None = field(default=None, metadata={"enum": Outcome})
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class TrialRecord:
    """One attempt at one trial, rebuilt from the trial events (times in session ns)."""

    trial_id: str
    posture: str | None
    frequency_hz: float | None
    repeat: int | None
    status: str  #: an ``Outcome``: completed | skipped | aborted | invalid
    reason: str
    start_ns: int
    end_ns: int
    hold_start_ns: int | None = None
    hold_end_ns: int | None = None
    attempt: int = 1  #: 1 for the first attempt of this trial id, 2 for its first redo, ...
    extra: dict[str, Any] = field(default_factory=dict)  #: the prompt's and trial_end's extra


def build_trials(events: list[Event], *, truncated: bool = False) -> list[TrialRecord]:
    """Rebuild trial attempts from events: one record per prompt (or lone trial_end).

    An attempt without a trial_end is ``aborted``: "file truncated" if the file was cut,
    otherwise "no trial_end recorded". A redo is a separate record with ``attempt`` > 1.
    A lone trial_end (its prompt lost, or a skipped trial) starts at the first event of its
    trial seen since the last attempt.
    """
    done: list[TrialRecord] = []
    open_: dict[str, TrialRecord] = {}
    attempts: dict[str, int] = {}
    orphan: dict[str, int] = {}  # first time of a trial's events without an open attempt

    def start(ev: Event, tid: str) -> TrialRecord:
        attempts[tid] = attempts.get(tid, 0) + 1
        return TrialRecord(tid, ev.posture, ev.frequency_hz, ev.repeat, Outcome.ABORTED, "",
                           ev.t_ns, ev.t_ns, attempt=attempts[tid], extra=dict(ev.extra))

    def close(rec: TrialRecord, status: str, reason: str) -> None:
        rec.status, rec.reason = status, reason
        done.append(rec)

    for ev in events:
        tid = ev.trial_id
        if tid is None:
            continue
        if ev.kind == EventKind.PROMPT:
            if tid in open_:
                close(open_.pop(tid), Outcome.ABORTED, "prompted again before its trial_end")
            open_[tid] = start(ev, tid)
            orphan.pop(tid, None)
            continue
        rec = open_.get(tid)
        if rec is None:
            if ev.kind != EventKind.TRIAL_END:
                orphan.setdefault(tid, ev.t_ns)
                continue
            rec = start(ev, tid)
            rec.start_ns = min(orphan.pop(tid, ev.t_ns), ev.t_ns)
        rec.end_ns = max(rec.end_ns, ev.t_ns)
        if ev.kind == EventKind.HOLD_START:
            rec.hold_start_ns = ev.t_ns
        elif ev.kind == EventKind.HOLD_END:
            rec.hold_end_ns = ev.t_ns
        elif ev.kind == EventKind.TRIAL_END:
            open_.pop(tid, None)
            rec.extra.update(ev.extra)
            close(rec, ev.outcome or Outcome.COMPLETED, ev.message)
    why = "file truncated" if truncated else "no trial_end recorded"
    for rec in open_.values():
        close(rec, Outcome.ABORTED, why)
    done.sort(key=lambda r: (r.start_ns, r.attempt))
    return done
