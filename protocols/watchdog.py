"""The watchdog: finds a sensor that stalls, disconnects or falls below its rate.

It is fed the sample batches (for stalls: no samples for ``stall_s``) and the rig's health
reports (disconnects, delivered rate below ``min_rate_fraction`` of the configured one).
Like a bluesky "suspender", it only judges; the runner decides what to do (pause, invalidate
the trial, reconnect, offer a redo).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from daq.stream import Health


@dataclass(frozen=True)
class Fault:
    """A sensor problem, in words an operator understands."""

    placement: str
    reason: str


class Watchdog:
    """Judges the sensors of a rig from their samples and health reports."""

    def __init__(self, placements: Iterable[str], *, stall_s: float = 1.0,
                 min_rate_fraction: float = 0.8) -> None:
        self.placements = tuple(placements)
        self.stall_ns = int(stall_s * 1e9)
        self.min_rate_fraction = min_rate_fraction
        self._last_sample_ns: dict[str, int] = {}
        self._health: dict[str, Health] = {}

    def arm(self, now_ns: int) -> None:
        """Start watching now: a sensor must deliver within ``stall_s`` from here."""
        self._last_sample_ns = dict.fromkeys(self.placements, now_ns)
        self._health.clear()

    def samples(self, placement: str, t_last_ns: int, now_ns: int) -> None:
        """Note that ``placement`` delivered samples (last one at ``t_last_ns``) at ``now_ns``."""
        # Arrival time, not sample time: a sensor whose sample-time model lags is not stalled.
        self._last_sample_ns[placement] = now_ns

    def health(self, h: Health) -> None:
        """Note a health report."""
        self._health[h.placement] = h

    def check(self, now_ns: int) -> list[Fault]:
        """The faults at ``now_ns`` (empty when every sensor is fine)."""
        faults: list[Fault] = []
        for p in self.placements:
            h = self._health.get(p)
            if h is not None and not h.connected:
                faults.append(Fault(p, f"{p} sensor disconnected" +
                                    (f" ({h.message})" if h.message else "")))
                continue
            last = self._last_sample_ns.get(p)
            if last is not None and now_ns - last > self.stall_ns:
                faults.append(Fault(p, f"{p} sensor stalled: no data for "
                                    f"{(now_ns - last) / 1e9:.1f} s"))
                continue
            if (h is not None and h.configured_hz > 0 and h.delivered_hz > 0
                    and h.delivered_hz < self.min_rate_fraction * h.configured_hz):
                faults.append(Fault(p, f"{p} sensor below its rate: {h.delivered_hz:.0f} of "
                                    f"{h.configured_hz:.0f} Hz"))
        return faults
