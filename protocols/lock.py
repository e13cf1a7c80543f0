"""The frequency lock: a trial's vibration counts only once the plate runs at the scheduled
frequency. A small machine with a deadline and a step, which the runner drives.

From ``start`` the plate's samples are kept for one window (``window_s``: 2 s, or 3 drive
cycles if longer); at the window's end and every 0.5 s after it the drive frequency is
measured on the plate's vertical acceleration. Within ``tolerance_hz`` of the scheduled one it
is ``LOCKED``; still not after ``timeout_s`` from the start, ``FAILED``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from daq.dsp.signals import drive_frequency, vertical_acceleration

RECHECK_NS = 500_000_000  #: after the first window, the lock is checked this often, ns
#: below this standard deviation of its vertical acceleration, m/s², the plate is not moving
STILL_M_S2 = 0.02


def lock_window_s(frequency_hz: float) -> float:
    """The window the drive frequency is measured over, s: 2 s, or 3 cycles if longer."""
    return max(2.0, 3.0 / frequency_hz)


class LockState(StrEnum):
    """Where a lock attempt stands after a step."""

    WAITING = "waiting"
    LOCKED = "locked"
    FAILED = "failed"


@dataclass(frozen=True)
class LockStep:
    """What a step found: the state, and the plate's measured frequency (None: no drive)."""

    state: LockState
    measured_hz: float | None = None


class FrequencyLock:
    """One attempt at locking on ``frequency_hz`` (see the module docstring)."""

    def __init__(self, frequency_hz: float, tolerance_hz: float, timeout_s: float,
                 now_ns: int) -> None:
        self.frequency_hz, self.tolerance_hz = frequency_hz, tolerance_hz
        self.window_ns = round(lock_window_s(frequency_hz) * 1e9)
        self.since_ns = now_ns
        self.timeout_ns = round(timeout_s * 1e9)
        self.deadline_ns = now_ns + self.window_ns  #: when the next step has something to do
        self._buf: list[tuple[NDArray[np.int64], NDArray[np.float32]]] = []

    def add(self, t_ns: NDArray[np.int64], acc: NDArray[np.float32]) -> None:
        """The plate's samples: times and a (3, n) block of ax, ay, az."""
        self._buf.append((t_ns, acc))

    def step(self, now_ns: int) -> LockStep:
        """Measure if the deadline has come: ``LOCKED``, ``FAILED`` or still ``WAITING``."""
        if now_ns < self.deadline_ns:
            return LockStep(LockState.WAITING)
        self.deadline_ns = now_ns + RECHECK_NS
        f = self._measure(now_ns)
        if f is not None and abs(f - self.frequency_hz) <= self.tolerance_hz:
            return LockStep(LockState.LOCKED, f)
        if now_ns - self.since_ns < self.timeout_ns:
            return LockStep(LockState.WAITING, f)
        return LockStep(LockState.FAILED, f)

    def _measure(self, now: int) -> float | None:
        """The plate's drive frequency over the last window, Hz; None if it is not moving or
        the window is not yet covered."""
        buf = [(t, a) for t, a in self._buf if t[-1] >= now - self.window_ns]
        self._buf = buf
        if not buf:
            return None
        t = np.concatenate([b[0] for b in buf])
        a = np.concatenate([b[1] for b in buf], axis=1).astype(np.float64)
        keep = t >= now - self.window_ns
        t, a = t[keep], a[:, keep]
        if t.size < 64 or (t[-1] - t[0]) < 0.8 * self.window_ns:
            return None
        fs = (t.size - 1) / ((t[-1] - t[0]) * 1e-9)
        a_vert, _ = vertical_acceleration(a[0], a[1], a[2])
        if float(np.std(a_vert)) < STILL_M_S2:
            return None
        return drive_frequency(a_vert, fs)
