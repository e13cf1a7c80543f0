"""What the runner and its surroundings exchange: the operator's commands and the questions
put to the operator, the status shown every tick, the interfaces of an operator and a rig,
and the results of a run.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

from daq.events import Outcome
from daq.stream import Health, StreamItem
from protocols.definition import Trial
from protocols.exposure import ExposureReading
from protocols.states import S, State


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
