"""Sensor recovery after the watchdog found a fault: a small machine with a deadline and a
step, which the runner drives while it is paused.

Each step that is due reconnects the failed sensors (``RECONNECT``), then waits 1.5 s; the
sensors are back (``RECOVERED``) once, after a reconnect, the watchdog finds no fault; after
``timeout_s`` without that the operator is asked (``TIMED_OUT``), and ``keep_trying`` starts
the clock again.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum

from protocols.watchdog import Fault

RETRY_NS = 1_500_000_000  #: between reconnects, ns


class RecoveryStep(StrEnum):
    """What a step asks the runner to do."""

    WAIT = "wait"
    RECONNECT = "reconnect"  #: reconnect ``placements`` and re-arm the watchdog
    RECOVERED = "recovered"
    TIMED_OUT = "timed out"


class SensorRecovery:
    """Bringing back the sensors of ``faults`` (see the module docstring)."""

    def __init__(self, faults: list[Fault], now_ns: int, timeout_s: float) -> None:
        self.faults = faults
        self.timeout_ns = round(timeout_s * 1e9)
        self.since_ns = now_ns
        self.deadline_ns = now_ns  #: when the next step has something to do
        self._reconnected = False

    @property
    def placements(self) -> list[str]:
        """The failed sensors."""
        return [f.placement for f in self.faults]

    def step(self, now_ns: int, faults_now: Callable[[], list[Fault]]) -> RecoveryStep:
        """One step; ``faults_now`` is the watchdog's check, asked only after a reconnect."""
        if now_ns < self.deadline_ns:
            return RecoveryStep.WAIT
        if self._reconnected and not faults_now():
            return RecoveryStep.RECOVERED
        if now_ns - self.since_ns > self.timeout_ns:
            return RecoveryStep.TIMED_OUT
        self._reconnected = True
        self.deadline_ns = now_ns + RETRY_NS
        return RecoveryStep.RECONNECT

    def keep_trying(self, now_ns: int) -> None:
        """The operator chose to wait longer: the timeout starts again."""
        self.since_ns = now_ns
        self._reconnected = False
