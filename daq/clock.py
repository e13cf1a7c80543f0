"""The session clock: what every time in a session is on, in integer ns.

The host monotonic clock on a real rig (``SystemClock``), a simulated one in tests and
``--fast`` runs (``SimulatedClock``). Everything that waits or stamps time takes a ``Clock``,
so a 3-hour session can be simulated in seconds and no test sleeps. (When each *sample* of a
sensor was taken is another matter: ``daq.sample_times`` rebuilds that on this clock.)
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

    def sleep_ns(self, ns: int) -> None:
        """Wait ``ns`` nanoseconds of session time (a simulated clock lands on it exactly)."""
        ...


class SystemClock:
    """Host monotonic clock (``time.monotonic_ns``)."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def sleep_ns(self, ns: int) -> None:
        self.sleep(ns / 1e9)


class SimulatedClock:
    """A clock that advances only when slept on: simulated time, as fast as the host allows."""

    def __init__(self, start_ns: int = 0) -> None:
        self._now = int(start_ns)

    def now_ns(self) -> int:
        return self._now

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self._now += round(seconds * 1e9)

    def sleep_ns(self, ns: int) -> None:
        if ns > 0:
            self._now += int(ns)

    def advance_ns(self, ns: int) -> None:
        self._now += int(ns)
