"""The run's states and its explicit transition table: anything the table does not allow is a
bug and raises.
"""

from __future__ import annotations

from enum import StrEnum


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


IN_TRIAL = (S.PROMPTING, S.SETTLING, S.HOLDING)


VIBRATING = (S.SETTLING, S.HOLDING)


class IllegalTransitionError(RuntimeError):
    """The runner tried a transition that ``TRANSITIONS`` does not allow."""
