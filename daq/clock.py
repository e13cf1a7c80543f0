"""Session clocks: the host monotonic clock, or a simulated one for tests and ``--fast`` runs.

Everything that waits or stamps time takes a ``Clock``, so a 3-hour session can be simulated in
seconds and no test sleeps.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now_ns(self) -> int:
        """Current session-clock time, ns."""
        ...

    def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` of session time."""
        ...


class SystemClock:
    """Host monotonic clock (``time.monotonic_ns``)."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class SimulatedClock:
    """A clock that advances only when slept on: simulated time, as fast as the host allows."""

    def __init__(self, start_ns: int = 0) -> None:
        self._now = int(start_ns)

    def now_ns(self) -> int:
        return self._now

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self._now += round(seconds * 1e9)

    def advance_ns(self, ns: int) -> None:
        self._now += int(ns)
