"""Per-sensor clock model: sample times rebuilt from bursty host receive times.

WIT frames carry no counter and no timestamp; all the host knows is when each read returned
(``t_host``) and how many samples it held. The last sample of a read cannot have arrived after
the read returned, so the points (k_last, t_host) lie on or above the line
``t = a + b·k`` of the device clock (k the sample index, b the true sample period), and their
lower envelope is that line. The model fits it robustly — iterated least squares on the points
nearest the envelope, the way Lab Streaming Layer's dejittering rejects late arrivals — and
gives each sample ``t = a + b·k``.

A dropped sample shifts every later point up by one period. When the floor of the residuals
over the last ``detect_s`` rises by more than ``drop_threshold`` periods above the floor of the
reads just before, the model counts the jump (rounded to whole samples) as suspected drops and
moves the index of the later points on, so the gap shows in the sample times and the fit stays
straight. A step back down undoes it (a latency spike, not a loss).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

IntArray = NDArray[np.int64]
#: fraction of a period by which a rise must exceed whole periods to count as a drop
WRAP_MARGIN = 0.002


class ClockModel:
    """Robust linear fit of host receive time against sample index, for one sensor.

    ``nominal_hz`` (the configured rate) is used only until the data span enough time
    to fit the period; the fitted ``rate_hz`` then follows the device's own clock.
    """

    def __init__(
        self,
        nominal_hz: float,
        *,
        window_s: float = 10.0,
        detect_s: float = 0.3,
        settle_s: float = 2.0,
        refit_s: float = 0.25,
        drop_threshold: float = 0.6,
    ) -> None:
        if not nominal_hz > 0:
            raise ValueError(f"nominal rate must be positive, got {nominal_hz} Hz")
        self.nominal_hz = float(nominal_hz)
        self._window_ns = window_s * 1e9
        self._detect_ns = detect_s * 1e9
        self._settle_ns = settle_s * 1e9
        self._refit_ns = refit_s * 1e9
        self._drop_threshold = drop_threshold
        self._t0: int | None = None
        self._K = np.empty(0)  # timing index of each read's last sample (drops included)
        self._T = np.empty(0)  # receive time of each read, ns since the first read
        self._C = np.empty(0)  # samples received up to and including each read
        self._a = 0.0
        self._b = 1e9 / self.nominal_hz
        self._last_fit_T = -np.inf
        self._span_ns = 0.0  # time since the first read
        self._last_t_ns: int | None = None
        #: samples received since start
        self.samples = 0
        #: suspected dropped samples since start
        self.suspected_drops = 0
        self._shift = 0

    @property
    def rate_hz(self) -> float:
        """Sample rate of the device clock as fitted, Hz (the nominal rate until settled)."""
        return 1e9 / self._b

    def delivered_hz(self, now_ns: int | None = None, over_s: float = 5.0) -> float:
        """Samples received per second over the last ``over_s`` up to ``now_ns``, Hz.

        Counts what arrived, so it falls when frames are lost or the sensor goes silent.
        """
        if self._t0 is None or self._T.size < 2:
            return 0.0
        T, C = self._T, self._C
        now = float(T[-1]) if now_ns is None else max(float(now_ns - self._t0), float(T[-1]))
        start = max(now - over_s * 1e9, float(T[0]))
        if now - start < 0.1e9:
            return 0.0
        j = int(np.searchsorted(T, start, side="right"))  # >= 1 since T[0] <= start
        return float((C[-1] - C[j - 1]) / (now - start) * 1e9)

    def update(
        self, t_host_ns: Sequence[int] | IntArray, n_samples: Sequence[int] | IntArray
    ) -> IntArray:
        """Add reads (receive time ns, samples in the read); return each new sample's time, ns.

        Times are strictly increasing across calls. Reads without samples are ignored.
        """
        t = np.asarray(t_host_ns, dtype=np.int64)
        n = np.asarray(n_samples, dtype=np.int64)
        keep = n > 0
        t, n = t[keep], n[keep]
        if t.size == 0:
            return np.empty(0, dtype=np.int64)
        if self._t0 is None:
            self._t0 = int(t[0])
        cum = self.samples + np.cumsum(n)
        self.samples = int(cum[-1])
        self._K = np.concatenate([self._K, (cum - 1 + self._shift).astype(np.float64)])
        self._T = np.concatenate([self._T, (t - self._t0).astype(np.float64)])
        self._C = np.concatenate([self._C, cum.astype(np.float64)])
        self._span_ns = float(self._T[-1])
        old = self._T[-1] - self._window_ns > self._T
        if old.any():
            cut = int(np.argmin(old))
            self._K, self._T, self._C = self._K[cut:], self._T[cut:], self._C[cut:]

        if self._span_ns >= self._settle_ns:
            self._detect_drops()
        if self._T[-1] - self._last_fit_T >= self._refit_ns or self._span_ns < self._settle_ns:
            self._fit()

        m = t.size
        k_last = self._K[-m:]
        total = int(n.sum())
        starts = np.cumsum(n) - n
        k = np.repeat(k_last - n + 1, n) + (np.arange(total) - np.repeat(starts, n))
        times = self._t0 + np.rint(self._a + self._b * k).astype(np.int64)
        # strictly increasing even when a refit moves the line back a little
        ramp = np.arange(total, dtype=np.int64)
        if self._last_t_ns is not None:
            times = np.maximum(times, self._last_t_ns + 1 + ramp)
        times = np.maximum.accumulate(times - ramp) + ramp
        self._last_t_ns = int(times[-1])
        return times

    def _fit(self) -> None:
        K, T = self._K, self._T
        self._last_fit_T = float(T[-1])
        if T.size < 3 or T[-1] - T[0] < 0.1e9:
            # too little data for a slope: keep the period, put the line on the envelope
            self._a = float(np.min(T - self._b * K))
            return
        a, b = self._a, self._b
        # the lower quartile's order statistic: the same points as `r <= np.quantile(r, 0.25)`
        # (linear interpolation never reaches the next value up), at a fraction of the cost
        q = int(0.25 * (T.size - 1))
        for _ in range(3):
            r = T - (a + b * K)
            m = r <= np.partition(r, q)[q]
            if int(m.sum()) < 3:
                break
            km, tm = K[m], T[m]
            k_mean, t_mean = float(km.sum()) / km.size, float(tm.sum()) / tm.size
            kc = km - k_mean
            denom = float(kc @ kc)
            if denom <= 0:
                break
            b = float(kc @ (tm - t_mean)) / denom
            a = t_mean - b * k_mean
        if b > 0:
            self._a, self._b = a, b

    def _detect_drops(self) -> None:
        K, T = self._K, self._T
        i0 = int(np.searchsorted(T, T[-1] - self._detect_ns))
        n_recent = T.size - i0
        if n_recent < 3 or i0 < 3:
            return
        # drops are rare: if the fitted rate and the counted one disagree, the fit is still
        # settling (a burst of stale bytes at open, say), and steps mean nothing yet
        counted_hz = (self._C[-1] - self._C[0]) / max(T[-1] - T[0], 1.0) * 1e9
        if abs(self.rate_hz / max(counted_hz, 1e-9) - 1) > 0.02:
            return
        r = T - (self._a + self._b * K)
        recent = float(np.min(r[i0:]))
        # a drop is a step up between neighbours: the last detect_s against as many reads
        # just before it (a slow drift of the envelope is no step)
        prev = r[max(0, i0 - max(n_recent, 5)) : i0]
        step = recent - float(np.min(prev))
        if step < -self._drop_threshold * self._b and self._shift > 0:
            # reads back early against the moved-on line: what looked like a drop was a
            # latency spike longer than detect_s (a starved host); take it back
            d = min(self._shift, round(-step / self._b))
            self._K[i0:] -= d
            self._shift -= d
            self.suspected_drops = max(0, self.suspected_drops - d)
            return
        if step <= self._drop_threshold * self._b:
            return
        d = max(1, round(step / self._b))
        # A rise of exactly one period to the top of the window's band is ambiguous: reads in
        # step with the samples (USB frames, simulated polls) make the envelope drift through
        # one period and wrap back by just that. Jitter puts a real drop above it. The times
        # move on either way; only the count waits for clearer evidence.
        band = recent - float(np.min(r))
        counted = d if (d > 1 or band > (1 + WRAP_MARGIN) * self._b) else 0
        # only the reads known to be late move on: earlier ones may be either side of the drop
        self._K[i0:] += d
        self._shift += d
        self.suspected_drops += counted
