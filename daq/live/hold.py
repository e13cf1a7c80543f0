"""The numbers of the live dashboard (it draws them): each sensor's vertical signal,
decimated, the live STHT of the hold in progress, and the curves of the completed holds.

Each head sensor's transmissibility against the seat at the drive frequency comes from the
injected ``Estimator`` over the hold so far; the study's head is the mean of the two sensors'
(``daq.dsp.estimators.head_stht``, the analysis's definition too).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from daq.dsp.estimators import head_stht
from daq.dsp.signals import G_M_S2
from daq.live.curves import Curve
from daq.stream import HEAD_PLACEMENTS

#: ``estimate(seat, head, t_s, f_hz) -> complex`` head/seat transmissibility at the drive
#: frequency; the CLI injects the lock-in of ``daq.dsp.signals`` (tests inject their own).
Series = NDArray[np.float64]
Estimator = Callable[[Series, Series, Series, float], complex]


@dataclass
class SensorState:
    """Decimation and gravity state of one sensor, and its vertical signal in the hold."""

    factor: int = 0
    gravity: NDArray[np.float64] | None = None
    carry_t: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    carry_a: NDArray[np.float64] = field(default_factory=lambda: np.empty((0, 3)))
    hold_t: list[NDArray[np.float64]] = field(default_factory=list)
    hold_v: list[NDArray[np.float64]] = field(default_factory=list)

    def take(self, t: Series, a: NDArray[np.float64], decimate_to_hz: float,
             gravity_tau_s: float) -> tuple[Series, Series] | None:
        """A batch's times (s) and accelerations ((n, 3), g), decimated to about
        ``decimate_to_hz`` and projected on the sensor's gravity direction (tracked with time
        constant ``gravity_tau_s``): (times, vertical acceleration in m/s²), or None while
        too few samples are carried over for one block."""
        n = t.shape[0]
        if self.factor == 0:
            if n < 2 or t[-1] <= t[0]:
                self.factor = 1
            else:
                fs_hz = (n - 1) / (t[-1] - t[0])
                self.factor = max(1, round(fs_hz / decimate_to_hz))
        if self.carry_t.size:
            t = np.concatenate([self.carry_t, t])
            a = np.concatenate([self.carry_a, a])
        m = (t.shape[0] // self.factor) * self.factor
        self.carry_t, self.carry_a = t[m:], a[m:]
        if m == 0:
            return None
        # Block means: a boxcar anti-alias filter, ample for 1-20 Hz drives at ~200 Hz.
        td = t[:m].reshape(-1, self.factor).mean(axis=1)
        ad = a[:m].reshape(-1, self.factor, 3).mean(axis=1)
        mean = ad.mean(axis=0)
        if self.gravity is None:
            self.gravity = mean
        else:
            span_s = td[-1] - td[0] + 1.0 / decimate_to_hz
            alpha = 1.0 - math.exp(-span_s / gravity_tau_s)
            self.gravity = self.gravity + alpha * (mean - self.gravity)
        norm = float(np.linalg.norm(self.gravity))
        unit = self.gravity / norm if norm > 0 else np.array([0.0, 0.0, 1.0])
        vert: Series = (ad @ unit - 1.0) * G_M_S2
        return td, vert

    def hold_series(self) -> tuple[Series, Series] | None:
        """(times, values) of the hold so far, or None before its first sample."""
        if not self.hold_t:
            return None
        return np.concatenate(self.hold_t), np.concatenate(self.hold_v)


def stht_magnitudes(per_sensor: Mapping[str, complex]) -> dict[str, float]:
    """location -> |STHT|: each head sensor's, and the study's head when both are there."""
    out = {p: abs(h) for p, h in per_sensor.items() if p in HEAD_PLACEMENTS}
    if all(p in out for p in HEAD_PLACEMENTS):
        return {"head": head_stht(out["forehead"], out["backhead"]), **out}
    return out


def hold_stht(sensors: Mapping[str, SensorState], estimate: Estimator,
              frequency_hz: float) -> dict[str, float] | None:
    """|STHT| of the hold so far: each head sensor's against the seat, and the head's; None
    while the seat has too few samples to estimate anything."""
    seat_state = sensors.get("seat")
    seat = seat_state.hold_series() if seat_state is not None else None
    if seat is None or seat[0].shape[0] < 4:
        return None
    t_seat, v_seat = seat
    out: dict[str, complex] = {}
    for head in HEAD_PLACEMENTS:
        state = sensors.get(head)
        hs = state.hold_series() if state is not None else None
        if hs is None or hs[0].shape[0] < 4:
            continue
        # Put the head on the seat's sample times: the estimator takes one time base.
        lo, hi = max(t_seat[0], hs[0][0]), min(t_seat[-1], hs[0][-1])
        keep = (t_seat >= lo) & (t_seat <= hi)
        if keep.sum() < 4:
            continue
        t = t_seat[keep]
        head_v = np.interp(t, hs[0], hs[1])
        out[head] = complex(estimate(v_seat[keep], head_v, t, frequency_hz))
    return stht_magnitudes(out)


class PostureCurves:
    """posture -> location -> frequency -> |STHT| of each completed hold."""

    def __init__(self) -> None:
        self._curves: dict[str, dict[str, dict[float, list[float]]]] = {}

    def add(self, posture: str, frequency_hz: float, values: Mapping[str, float]) -> None:
        """A completed hold's |STHT| per location."""
        per_loc = self._curves.setdefault(posture, {})
        for loc, v in values.items():
            per_loc.setdefault(loc, {}).setdefault(frequency_hz, []).append(v)

    def measured(self, posture: str) -> dict[str, Curve]:
        """location -> (frequencies, mean |STHT| of the completed holds) of ``posture``."""
        out: dict[str, Curve] = {}
        for loc, by_f in self._curves.get(posture, {}).items():
            freqs = sorted(by_f)
            out[loc] = (freqs, [float(np.mean(by_f[f])) for f in freqs])
        return out
