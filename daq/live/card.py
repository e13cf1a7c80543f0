"""The trial card: what the operator reads first, from across the lab.

Which trial of how many, the phase and its time left, the session's time left, what to tell
the subject, the STHT of *this* hold beside the model, and the clock time of the data on
screen (so that a view that fell behind shows it). ``trial_card`` is a pure function of a
``CardState``; ``Progress`` knows the plan and counts what is done.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace

from daq.events import EventKind
from daq.live.blueprint import NAMES
from daq.stream import PLACEMENTS, Event, Health


@dataclass(frozen=True)
class PlannedTrial:
    """One trial of the plan, as the dashboard needs it (durations in s)."""

    trial_id: str
    posture: str
    frequency_hz: float
    hold_s: float  #: vibration time: settle and steady hold
    rest_s: float
    planned: bool = True  #: False: skipped by the plan itself (takes no time)


class Progress:
    """Trial N of M and the session's time left, from the plan and the trials that ended.

    ``trials`` is the whole plan in order (a resumed session's kept trials included, named in
    ``done``). The time left counts the phase in progress, the rest of the current trial and
    every planned trial not done yet; the operator's answers and the frequency lock come on
    top, so it is a lower bound ("about").
    """

    def __init__(self, trials: Sequence[PlannedTrial] = (), done: Iterable[str] = ()) -> None:
        self.trials = list(trials)
        self._index = {t.trial_id: i for i, t in enumerate(self.trials)}
        self._done = {t for t in done if t in self._index}

    @property
    def total(self) -> int:
        """Trials in the plan."""
        return len(self.trials)

    @property
    def done(self) -> int:
        """Trials of the plan completed or skipped."""
        return len(self._done)

    def number(self, trial_id: str | None) -> int | None:
        """1-based position of ``trial_id`` in the plan, None if it is not in it."""
        i = self._index.get(trial_id or "")
        return None if i is None else i + 1

    def finish(self, trial_id: str | None) -> None:
        """``trial_id`` ended for good (completed or skipped)."""
        if trial_id in self._index:
            self._done.add(trial_id)

    def upcoming(self, current: str | None) -> list[PlannedTrial]:
        """Planned trials still to run after ``current``, in plan order."""
        return [t for t in self.trials
                if t.planned and t.trial_id not in self._done and t.trial_id != current]

    def left_s(self, current: str | None, phase: str, phase_left_s: float,
               phase_s: float | None = None) -> float | None:
        """Session time left, s: the phase's ``phase_left_s``, then the rest of trial
        ``current`` after ``phase`` (which lasts ``phase_s``), then the upcoming trials."""
        if not self.trials:
            return None
        later = self.upcoming(current)
        left = sum(t.hold_s + t.rest_s for t in later) - (later[-1].rest_s if later else 0.0)
        if phase == "rest":
            return left + max(0.0, phase_left_s)
        i = self._index.get(current or "")
        if i is None:
            return left
        trial = self.trials[i]
        rest = trial.rest_s if later else 0.0
        if phase == "prompt":
            after = trial.hold_s + rest
        elif phase == "settle":
            after = max(0.0, trial.hold_s - (phase_s or 0.0)) + rest
        else:  # the hold, or the trial over: only its rest is left
            after = rest
        return left + max(0.0, phase_left_s) + after


@dataclass(frozen=True)
class CardState:
    """Everything the card shows; times in s, STHT as magnitudes."""

    trial_id: str | None = None
    posture: str | None = None
    frequency_hz: float | None = None
    repeat: int | None = None
    attempt: int = 1
    phase: str = ""  #: the last trial event's kind, or "" before the first one
    phase_left_s: float | None = None  #: None: the phase has no fixed length
    in_phase_s: float = 0.0
    number: int | None = None  #: N of "trial N of M"
    total: int = 0  #: M; 0 when the plan is not known
    session_left_s: float | None = None
    done: int = 0  #: trials of the plan completed or skipped
    instruction: str = ""  #: what to tell the subject (prompt)
    outcome: str = ""  #: how the trial ended (trial_end)
    stht: tuple[tuple[str, float], ...] = ()  #: (location, |STHT|) of this hold, head first
    model: float | None = None  #: the model's head |STHT| at this frequency
    next_trial: PlannedTrial | None = None  #: shown during the rest
    next_number: int | None = None
    paused: str = ""  #: why the run is paused, "" when it is not
    ended: str = ""  #: the session's end ("completed", "aborted"), "" while it runs
    clock_s: float | None = None  #: wall-clock time of the data, s since the epoch
    link_lag_s: float | None = None  #: how far the viewers' link is behind, s


_PHASES = {"prompt": "ANNOUNCED", "settle": "SETTLING", "hold_start": "HOLD",
           "hold_end": "HOLD OVER", "trial_end": "DONE", "rest": "REST"}
#: a link this far behind is said on the card, s
LINK_LAG_SHOWN_S = 3.0


def duration_text(s: float) -> str:
    """``1 h 05 min``, ``12 min``, ``45 s``: a time left, read at a glance."""
    s = max(0.0, s)
    if s < 60:
        return f"{s:.0f} s"
    m = math.ceil(s / 60)
    return f"{m // 60} h {m % 60:02d} min" if m >= 60 else f"{m} min"


def _which(number: int | None, total: int, trial_id: str | None) -> str:
    if number is not None and total:
        return f"Trial {number} of {total}"
    return f"Trial {trial_id or '?'}"


def _trial_words(posture: str | None, frequency_hz: float | None) -> str:
    f = "?" if frequency_hz is None else format(frequency_hz, "g")
    return f"{posture or '?'} · {f} Hz"


def trial_card(c: CardState) -> str:
    """The card as markdown: a headline, the phase, progress, then details."""
    running = not c.ended
    lines: list[str] = []
    if c.ended:
        lines.append(f"# Session {c.ended}")
    elif c.phase in ("", "rest"):
        left = f" · {duration_text(c.phase_left_s or 0.0)} left" if c.phase == "rest" else ""
        lines.append("# Rest" + left if c.phase else "# Waiting for the first trial")
        if c.next_trial is not None:
            lines.append(f"## Next: {_which(c.next_number, c.total, c.next_trial.trial_id)} · "
                         f"{_trial_words(c.next_trial.posture, c.next_trial.frequency_hz)}")
    else:
        lines.append(f"# {_which(c.number, c.total, c.trial_id)} · "
                     f"{_trial_words(c.posture, c.frequency_hz)}")
        name = _PHASES.get(c.phase, c.phase)
        if c.phase == "trial_end":
            lines.append(f"## {name} · {c.outcome or 'ended'}")
        elif c.phase_left_s is not None and c.phase != "prompt":
            lines.append(f"## {name} · {c.phase_left_s:.0f} s left")
        else:
            lines.append(f"## {name} · for {c.in_phase_s:.0f} s")
    if c.paused and running:
        lines.append(f"## PAUSED — {c.paused}")
    progress = []
    if c.total and c.session_left_s is not None and running:
        progress.append(f"session about **{duration_text(c.session_left_s)}** left")
    if c.total:
        progress.append(f"{c.done} of {c.total} done")
    if progress:
        lines.append(" · ".join(progress) + "  ")
    if c.phase == "prompt" and c.instruction and running:
        lines.append(f"Tell the subject: *{c.instruction}*  ")
    if c.stht and c.phase not in ("", "rest") and running:
        words = []
        for loc, v in c.stht:
            if loc == "head":
                ref = "" if c.model is None else f" (model {c.model:.2f})"
                words.append(f"**{NAMES['head']} {v:.2f}**{ref}")
            else:
                words.append(f"{NAMES.get(loc, loc)} {v:.2f}")
        lines.append("STHT this hold: " + " · ".join(words) + "  ")
    foot = []
    if c.clock_s is not None:
        foot.append(f"data of `{time.strftime('%H:%M:%S', time.localtime(c.clock_s))}`")
    if c.link_lag_s is not None and c.link_lag_s >= LINK_LAG_SHOWN_S:
        foot.append(f"**viewer link {c.link_lag_s:.0f} s behind**")
    if c.trial_id and c.phase not in ("", "rest") and running:
        foot.append(f"`{c.trial_id}`" + (f" attempt {c.attempt}" if c.attempt > 1 else ""))
    if foot:
        lines += ["", " · ".join(foot)]
    return "\n".join(lines)


def health_table(health: Mapping[str, Health]) -> str:
    """The sensor table, narrow enough for a quarter of a 1280-pixel screen."""
    rows = ["| sensor | Hz | drops | errors | V |", "|---|---|---|---|---|"]
    notes = []
    for p in PLACEMENTS:
        x = health.get(p)
        if x is None:
            continue
        batt = "—" if x.battery_v is None else f"{x.battery_v:.2f}"
        rate = f"{x.delivered_hz:.0f}" if x.connected else "**LOST**"
        rows.append(f"| {NAMES[p]} | {rate} | {x.suspected_drops} | {x.checksum_errors} | "
                    f"{batt} |")
        if x.message:
            notes.append(f"**{NAMES[p]}**: {x.message}")
    configured = {f"{x.configured_hz:.0f}" for x in health.values()}
    rows.append("")
    rows.append(f"expected {'/'.join(sorted(configured))} Hz" + (" · " if notes else "")
                + " · ".join(notes))
    return "\n".join(rows)


def card_for(card: CardState, progress: Progress, ev: Event) -> CardState:
    """``card`` with the fields that change with the trial event ``ev``."""
    extra = ev.extra or {}
    dur = extra.get("duration_s")
    attempt = extra.get("attempt")
    nxt = None
    if ev.kind == EventKind.REST:
        upcoming = progress.upcoming(ev.trial_id)
        nxt = upcoming[0] if upcoming else None
    instruction = extra.get("instruction") if ev.kind == EventKind.PROMPT else card.instruction
    return replace(
        card, trial_id=ev.trial_id, posture=ev.posture,
        frequency_hz=ev.frequency_hz, repeat=ev.repeat,
        attempt=attempt if isinstance(attempt, int) else 1, phase=ev.kind,
        phase_left_s=float(dur) if isinstance(dur, (int, float)) else None,
        number=progress.number(ev.trial_id), total=progress.total,
        instruction=str(instruction or ""), outcome=ev.outcome or "",
        next_trial=nxt, next_number=progress.number(nxt.trial_id) if nxt else None)
