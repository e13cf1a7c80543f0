"""The exposure guard: cumulative ISO 2631-1 Wk-weighted VDV of the seat over a session.

The guard is for the subject's safety, so it counts every seat sample the runner receives, from
the session's first to its last, whatever the runner is doing: frequency lock, settle time,
hold, rest, and trials that end skipped, invalid, aborted or redone. ``VDV = (∫ aw⁴ dt)^(1/4)``
is accumulated on-line: the seat's axes are projected on their gravity direction (their mean
over the first second) and weighted by ``WeightingFilter`` (the bilinear Wk filter at the
seat's own rate, its state carried from batch to batch, so batches add no start-up
transients), and ``aw⁴`` is summed.
Batches are weighted a second at a time (about 0.2 ms of CPU per second of data at 1.6 kHz).
A resumed session starts from the total of the run it resumes (``initial_vdv_m_s175``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daq.dsp.iso2631 import WeightingFilter
from daq.dsp.signals import G_M_S2

#: Samples are weighted once this much record gives the seat's rate for the filter, ns.
_RATE_FROM_NS = 1_000_000_000
#: A pause between batches longer than this is not counted as sampled time, ns.
_PAUSE_NS = 500_000_000


@dataclass(frozen=True)
class ExposureReading:
    """The guard's figures at one moment (VDV in m/s^1.75)."""

    vdv_total_m_s175: float  #: session so far (with what a resumed session carried over)
    vdv_trial_m_s175: float  #: the trial in progress since its prompt (or the last one)
    action_m_s175: float
    limit_m_s175: float

    @property
    def action(self) -> str:
        """``ok``, ``warning`` (at or above the action value) or ``limit``."""
        if self.vdv_total_m_s175 >= self.limit_m_s175:
            return "limit"
        if self.vdv_total_m_s175 >= self.action_m_s175:
            return "warning"
        return "ok"

    def as_extra(self) -> dict[str, Any]:
        """The fields of an ``exposure`` event's ``extra``."""
        return {
            "vdv_total_m_s175": round(self.vdv_total_m_s175, 4),
            "vdv_trial": round(self.vdv_trial_m_s175, 4),
            "action_value_m_s175": self.action_m_s175,
            "limit_value_m_s175": self.limit_m_s175,
            "action": self.action,
        }


class ExposureGuard:
    """Accumulates the seat's Wk-weighted ``aw⁴`` over every sample given and reports the VDV.

    ``add`` only queues a batch; the queue is weighted at a reading, at ``begin``/``end`` and
    once it holds a second, so the cost per second of data is a handful of numpy calls
    whatever the batches' length. ``begin()`` marks the start
    of a trial (its prompt) and ``end()`` its end, for the trial's own share
    (``vdv_trial_m_s175``); neither starts or stops the counting.
    """

    def __init__(self, action_m_s175: float = 9.1, limit_m_s175: float = 21.0,
                 initial_vdv_m_s175: float = 0.0) -> None:
        self.action_m_s175 = action_m_s175
        self.limit_m_s175 = limit_m_s175
        self._carried4 = initial_vdv_m_s175**4
        self._sum4 = 0.0  # Σ aw⁴ of this run's weighted samples, (m/s²)⁴
        self._intervals = 0  # sample intervals seen, and their total time: the sampling period
        self._span_ns = 0
        self._last_ns: int | None = None
        self._queue: list[tuple[NDArray[np.float32], ...]] = []  # batches not yet weighted
        self._queued_ns = 0
        self._gravity = np.zeros(3)  # the first second's mean of the axes, g
        self._filter: WeightingFilter | None = None
        self._trial_from = 0.0  # _sum4 at the trial's begin(), and at its end() once ended
        self._trial_to: float | None = None

    def begin(self) -> None:
        """A trial starts (its prompt): its share is counted from here."""
        self._weigh()
        self._trial_from, self._trial_to = self._sum4, None

    def add(self, t_ns: NDArray[np.int64], ax_g: NDArray[np.float32], ay_g: NDArray[np.float32],
            az_g: NDArray[np.float32]) -> None:
        """Add seat samples (acceleration in g, sample times in ns), whatever the run's state."""
        n = len(t_ns)
        if n == 0:
            return
        first, last = int(t_ns[0]), int(t_ns[-1])
        self._intervals += n - 1
        self._span_ns += last - first
        self._queued_ns += last - first
        if self._last_ns is not None and 0 < first - self._last_ns <= _PAUSE_NS:
            self._intervals += 1
            self._span_ns += first - self._last_ns
        self._last_ns = last
        self._queue.append((ax_g, ay_g, az_g))
        if self._queued_ns >= _RATE_FROM_NS:
            self._weigh()

    def _weigh(self) -> None:
        """Weight the queued batches and add their ``aw⁴``."""
        if not self._queue:
            return
        if self._filter is None:
            if self._span_ns < _RATE_FROM_NS or self._intervals < 64:
                return  # the rate is not known yet: keep them queued
            # Fixed from here: the seat moves along gravity, so any second's mean gives its
            # direction, and a fixed offset (any error in it is a constant) adds no transient.
            first = np.array([[float(np.mean(c, dtype=np.float64)) for c in b]
                              for b in self._queue])
            self._gravity = first.mean(axis=0)
            self._filter = WeightingFilter(self._intervals / (self._span_ns * 1e-9))
        g = self._gravity
        g_norm = float(np.linalg.norm(g))
        axes = [np.concatenate([b[i] for b in self._queue]).astype(np.float64) for i in range(3)]
        self._queue, self._queued_ns = [], 0
        if g_norm == 0.0:
            return
        v = axes[0] * (g[0] / g_norm)
        v += axes[1] * (g[1] / g_norm)
        v += axes[2] * (g[2] / g_norm)
        v -= g_norm
        v *= G_M_S2
        aw = self._filter(v)
        aw *= aw
        self._sum4 += float(np.einsum("i,i->", aw, aw))

    def _dose4(self, sum4: float) -> float:
        """``sum4`` times the sampling period: a fourth power of VDV, m⁴/s⁷."""
        return sum4 * self._span_ns * 1e-9 / self._intervals if self._intervals else 0.0

    def reading(self) -> ExposureReading:
        """Current figures."""
        self._weigh()
        total = (self._carried4 + self._dose4(self._sum4)) ** 0.25
        to = self._sum4 if self._trial_to is None else self._trial_to
        trial = self._dose4(max(to - self._trial_from, 0.0)) ** 0.25
        return ExposureReading(total, trial, self.action_m_s175, self.limit_m_s175)

    def end(self) -> ExposureReading:
        """The trial ends: its share stops growing (the session total does not)."""
        self._weigh()
        if self._trial_to is None:
            self._trial_to = self._sum4
        return self.reading()


@dataclass(frozen=True)
class GateStep:
    """One reading of the gate: the guard's figures, whether the action value was just
    reached (warn once), and whether the run must stop (at the limit, not overridden)."""

    reading: ExposureReading
    warn: bool
    stop: bool


class ExposureGate:
    """The exposure gate: a small machine with a deadline and a step, which the runner drives.

    Every second of the session (``deadline_ns``) ``step`` reads the guard; at the action
    value it warns once; at the limit it stops the run until the operator overrides it (or
    aborts), and a plate is not started at the limit (``blocks_start``).
    """

    def __init__(self, guard: ExposureGuard, period_s: float = 1.0) -> None:
        self.guard = guard
        self.period_ns = round(period_s * 1e9)
        self.deadline_ns = 0  #: when the next reading is due
        self.overridden = False
        self._warned = False

    def step(self, now_ns: int) -> GateStep | None:
        """The reading if one is due, else None."""
        if now_ns < self.deadline_ns:
            return None
        self.deadline_ns = now_ns + self.period_ns
        r = self.guard.reading()
        warn = r.action != "ok" and not self._warned
        self._warned = self._warned or warn
        return GateStep(r, warn, r.action == "limit" and not self.overridden)

    def blocks_start(self) -> bool:
        """True at the limit unless the operator overrode it: no plate is started."""
        return self.guard.reading().action == "limit" and not self.overridden

    def read_now(self) -> None:
        """Make the next step read at once."""
        self.deadline_ns = 0

    def override(self) -> None:
        """The operator goes on past the limit."""
        self.overridden = True
