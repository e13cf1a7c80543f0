"""The exposure guard: cumulative ISO 2631-1 Wk-weighted VDV of the seat over a session.

VDV adds by fourth powers, ``VDV_total = (Σ VDV_i⁴)^(1/4)``, so each exposure (one hold) is
weighted on its own and added when it ends. The seat signal is averaged down to about 200 Hz
first: the drive is 1-5 Hz and Wk above 100 Hz is negligible, and recomputing the weighting of
the whole hold once a second stays cheap at that rate while avoiding filter start-up transients
that a chunk-by-chunk filter would add at every chunk.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from analysis.iso2631 import vdv, wk_weight
from analysis.signals import vertical_acceleration

_TARGET_HZ = 200.0


@dataclass(frozen=True)
class ExposureReading:
    """The guard's figures at one moment (VDV in m/s^1.75)."""

    vdv_total_m_s175: float  #: session so far, including the hold in progress
    vdv_trial_m_s175: float  #: the hold in progress (or the last one)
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
    """Accumulates the seat's vertical acceleration during holds and reports the VDV."""

    def __init__(self, action_m_s175: float = 9.1, limit_m_s175: float = 21.0,
                 initial_vdv_m_s175: float = 0.0) -> None:
        self.action_m_s175 = action_m_s175
        self.limit_m_s175 = limit_m_s175
        self._past4 = initial_vdv_m_s175**4  # fourth power of the VDV of finished holds
        self._chunks: list[NDArray[np.float32]] = []
        self._t_first_ns: int | None = None
        self._t_last_ns: int | None = None
        self._n = 0
        self._trial = 0.0

    def begin(self) -> None:
        """Start a new exposure (a hold)."""
        self.end()
        self._trial = 0.0

    def add(self, t_ns: NDArray[np.int64], ax_g: NDArray[np.float32], ay_g: NDArray[np.float32],
            az_g: NDArray[np.float32]) -> None:
        """Add seat samples (acceleration in g) of the hold in progress."""
        if len(t_ns) == 0:
            return
        if self._t_first_ns is None:
            self._t_first_ns = int(t_ns[0])
        self._t_last_ns = int(t_ns[-1])
        self._chunks.append(np.stack([ax_g, ay_g, az_g]).astype(np.float32))
        self._n += len(t_ns)

    def _current(self) -> float:
        if self._n < 64 or self._t_first_ns is None or self._t_last_ns is None:
            return 0.0
        a = np.concatenate(self._chunks, axis=1).astype(np.float64)
        fs = (self._n - 1) / max((self._t_last_ns - self._t_first_ns) * 1e-9, 1e-9)
        k = max(1, int(fs // _TARGET_HZ))
        m = (a.shape[1] // k) * k
        a = a[:, :m].reshape(3, -1, k).mean(axis=2)
        a_vert, _ = vertical_acceleration(a[0], a[1], a[2])
        return vdv(wk_weight(a_vert, fs / k), fs / k)

    def reading(self) -> ExposureReading:
        """Current figures; recomputes the weighting of the hold in progress."""
        if self._chunks:
            self._trial = self._current()
        total = (self._past4 + self._trial**4) ** 0.25
        return ExposureReading(total, self._trial, self.action_m_s175, self.limit_m_s175)

    def end(self) -> ExposureReading:
        """Finish the exposure in progress: its VDV joins the session total."""
        r = self.reading()
        self._past4 += self._trial**4
        self._trial = 0.0  # now part of the past: counted once
        self._chunks.clear()
        self._t_first_ns = self._t_last_ns = None
        self._n = 0
        return ExposureReading(self._past4**0.25, r.vdv_trial_m_s175, self.action_m_s175,
                               self.limit_m_s175)
