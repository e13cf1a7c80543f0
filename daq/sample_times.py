"""Per-sensor sample-time model: each sample's time rebuilt from bursty host receive times.

WIT frames carry no counter and no timestamp; all the host knows is when each read returned
(``t_host``) and how many samples it held. The last sample of a read cannot have arrived
before it was generated, so the points (k_last, t_host) lie on or above the line
``t = a + b·k`` of the device clock (k the sample index, b the true sample period): the line
is their lower envelope, and each sample gets ``t = a + b·k``. Over short spans the line is
the lower hull's supporting line of least mean residual; over longer ones a least-squares
line through the floors of 2 s stretches (steadier in slope when read and write cadences
beat), set onto the envelope of the newest 16 s. The newest stretch is left out of the fit,
so a step not yet judged cannot tilt it.

A dropped sample lifts every later point by one period, for good. A drop is counted when the
floor of the newest stretch sits, in whole periods, above the envelope, on two updates in a
row. How long that stretch must be depends on how much the floor wanders by itself: 1 or 2 s
when the floors of its quarters over the history held within 0.3 periods, else 4 or 8 s (a
beating cadence); a silence (a disconnect) is judged over 0.2 s. Until the first stretch
is judged (4 s or so in; 24 s under a beating cadence) the line is fitted across any step there,
tilted by it rather than stepped: the floors of that warm-up's quarter seconds are fitted by
two parallel lines, and a whole-period step between them is counted if they hold the floors
as closely as a steady stream's (a beating cadence's do not: there such a drop may go
uncounted, never counted twice). The index of the later reads then moves on, so the gap
shows in the sample times; samples already returned keep theirs.
Refits never jump the emitted times: the change is slewed away, ``slew`` periods a sample.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]

#: No read for longer than this and the delivered rate counts the silence too, ns.
SILENT_AFTER_NS = 0.5e9


def _lower_hull(x: FloatArray, y: FloatArray) -> list[int]:
    """Indices of the lower convex hull of points sorted by strictly increasing ``x``."""
    hull: list[int] = []
    xs, ys = x.tolist(), y.tolist()
    for i in range(len(xs)):
        while len(hull) >= 2:
            o, p = hull[-2], hull[-1]
            if (xs[p] - xs[o]) * (ys[i] - ys[o]) - (ys[p] - ys[o]) * (xs[i] - xs[o]) <= 0:
                hull.pop()
            else:
                break
        hull.append(i)
    return hull


def _run_starts(sorted_keys: IntArray) -> IntArray:
    """Where each run of equal keys starts in a sorted array: the first of each value (what
    ``np.unique(..., return_index=True)`` finds, without its sort)."""
    new = np.empty(sorted_keys.shape[0], dtype=bool)
    new[:1] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=new[1:])
    return np.flatnonzero(new)


class SampleTimeModel:
    """Lower-envelope linear fit of host receive time against sample index, for one sensor.

    ``nominal_hz`` (the configured rate) is used only until the data span enough time
    to fit the period; the fitted ``rate_hz`` then follows the device's own clock.
    """

    def __init__(
        self,
        nominal_hz: float,
        *,
        window_s: float = 60.0,
        after_s: tuple[float, ...] = (1.0, 2.0, 4.0, 8.0),
        settle_s: float = 2.0,
        refit_s: float = 0.25,
        chunk_s: float = 2.0,
        anchor_s: float = 16.0,
        slew: float = 0.05,
    ) -> None:
        if not nominal_hz > 0:
            raise ValueError(f"nominal rate must be positive, got {nominal_hz} Hz")
        self.nominal_hz = float(nominal_hz)
        self._window_ns = window_s * 1e9
        self._posts_ns = [s * 1e9 for s in after_s]
        self._post_ns = self._posts_ns[0]  # newest stretch left out of the fit
        self._fast_ns = 0.2e9  # post stretch for silences
        self._silence_ns = 0.1e9  # a floor this far up is a silence, not latency
        self._steady = 0.3  # spread of quarter floors, periods, for a short stretch
        self._lever = 2.0  # fitted span, in post stretches, before steps are judged
        self._quarters = 8  # quarter stretches of history whose floors must stay close
        self._quarter_steps = np.arange(self._quarters, -1, -1)
        self._settle_ns = settle_s * 1e9
        self._refit_ns = refit_s * 1e9
        self._chunk_ns = chunk_s * 1e9
        self._bucket_ns = 0.05e9  # envelope candidates for the hull: one per 50 ms
        self._anchor_ns = anchor_s * 1e9
        self._slew = slew  # largest correction per sample, in periods
        self._t0: int | None = None
        self._K = np.empty(0)  # timing index of each read's last sample (drops included)
        self._T = np.empty(0)  # receive time of each read, ns since the first read
        self._C = np.empty(0)  # samples received up to and including each read
        self._a = 0.0
        self._b = 1e9 / self.nominal_hz
        self._last_fit_T = -np.inf
        self._span_ns = 0.0  # time since the first read
        self._last_t_ns: int | None = None
        self._offset = 0.0  # emitted minus fitted time still to slew away, ns
        self._offset_c = 0  # received-sample count at which _offset holds
        self._pending = 0  # drop size seen at the last update, not yet confirmed
        self._judged_ns = np.inf  # start of the first post stretch judged (later: no warm-up)
        self._warm_pending: tuple[int, float] | None = None  # warm-up step (size, where)
        self._warm_chunk_ns = 0.25e9  # floors of this stretch for a step in the warm-up
        self._warm_T = -np.inf  # when the warm-up was last looked at for a step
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

        Counts what arrived, so it falls when frames are lost or the sensor goes silent. The
        samples received since the read at the window's start are divided by the span of
        sample indices they cover and scaled by the fitted device rate: the rate of the
        device less its drops, free of read-time jitter (dividing by host time is off by up
        to a read's latency per window, about 1 % at 1.6 kHz in 50 ms reads). While the fit
        disagrees with the host-time count by over 2 % (settling), or after a silence of more
        than :data:`SILENT_AFTER_NS`, the host-time count (silence included) is reported.
        """
        if self._t0 is None or self._T.size < 2:
            return 0.0
        T, K, C = self._T, self._K, self._C
        last = float(T[-1])
        now = last if now_ns is None else max(float(now_ns - self._t0), last)
        # the last read at or before the window's start (the first read if none is)
        j = max(int(np.searchsorted(T, now - over_s * 1e9, side="right")) - 1, 0)
        end = now if now - last > SILENT_AFTER_NS else last
        if end - float(T[j]) < 0.1e9:
            return 0.0
        received = float(C[-1] - C[j])
        counted = received / (end - float(T[j])) * 1e9
        if end > last or K[-1] <= K[j]:
            return counted
        fitted = received / float(K[-1] - K[j]) * self.rate_hz
        return fitted if abs(fitted / max(counted, 1e-9) - 1) <= 0.02 else counted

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
        # reads older than the window (the times increase: a prefix) are let go
        cut = int(np.searchsorted(self._T, self._T[-1] - self._window_ns))
        if cut:
            self._K, self._T, self._C = self._K[cut:], self._T[cut:], self._C[cut:]

        m = t.size
        total = int(n.sum())
        c0 = self.samples - total  # received-sample count of the first new sample
        k0 = float(self._K[-m] - n[0] + 1)  # its index, before any shift below
        if self._span_ns >= self._settle_ns + self._posts_ns[0]:
            self._detect_drops()
        if self._T[-1] - self._last_fit_T >= self._refit_ns or self._span_ns < self._settle_ns:
            a, b = self._a, self._b
            self._fit()
            if self._span_ns >= self._settle_ns:
                # keep emitted times continuous across the refit; the jump is slewed away
                jump = self._a - a + (self._b - b) * k0
                self._offset = float(self._offset_at(np.array([c0]))[0]) - jump
                self._offset_c = c0
        k_last = self._K[-m:]
        starts = np.cumsum(n) - n
        k = np.repeat(k_last - n + 1, n) + (np.arange(total) - np.repeat(starts, n))
        # the slew runs on samples received, so a drop's gap is not slewed away
        offset = self._offset_at(c0 + np.arange(total, dtype=np.float64))
        times = self._t0 + np.rint(self._a + self._b * k + offset).astype(np.int64)
        # strictly increasing even when a refit moves the line back a little
        ramp = np.arange(total, dtype=np.int64)
        if self._last_t_ns is not None:
            times = np.maximum(times, self._last_t_ns + 1 + ramp)
        times = np.maximum.accumulate(times - ramp) + ramp
        self._last_t_ns = int(times[-1])
        return times

    def _offset_at(self, c: FloatArray) -> FloatArray:
        """Slew offset left at received-sample counts ``c``, ns (``slew`` periods less a sample)."""
        done = self._slew * self._b * np.maximum(c - self._offset_c, 0.0)
        left: FloatArray = np.sign(self._offset) * np.maximum(abs(self._offset) - done, 0.0)
        return left

    def _fit(self) -> None:
        K, T = self._K, self._T
        self._last_fit_T = float(T[-1])
        # a step not yet confirmed as a drop must not tilt the line: leave out the newest
        # after_s once there is enough older data
        end = int(np.searchsorted(T, T[-1] - self._post_ns))
        if T[end - 1] - T[0] < 1e9 if end > 0 else True:
            end = T.size
        K, T = K[:end], T[:end]
        if T.size < 3 or T[-1] - T[0] < 0.1e9:
            # too little data for a slope: keep the period, put the line on the envelope
            self._a = float(np.min(T - self._b * K))
            return
        a, b = self._a, self._b
        k_ref = float(K[0])
        span = float(T[-1]) - float(T[0])
        # Short spans: the lower hull, and of its supporting lines the one of least mean
        # residual (the edge over the mean index). Longer ones: a least-squares line through
        # the floors of chunk_s stretches, whose slope is far steadier than that of any one
        # hull edge (two floors a few seconds apart) when read and write cadences beat.
        chunk = self._chunk_ns if span >= 3 * self._chunk_ns else self._bucket_ns
        bucket = ((T - T[0]) // chunk).astype(np.int64)
        starts = _run_starts(bucket)
        counts = np.diff(np.append(starts, T.size))
        x_mean = float(K.mean()) - k_ref
        for _ in range(4):
            r = T - (a + b * K)
            lows = np.minimum.reduceat(r, starts)
            at_low = np.flatnonzero(r == np.repeat(lows, counts))
            pick = at_low[_run_starts(bucket[at_low])]  # one per stretch
            x, y = K[pick] - k_ref, r[pick]
            if chunk == self._chunk_ns:
                xc = x - x.mean()
                slope = float(xc @ (y - y.mean())) / float(xc @ xc)
            else:
                hull = _lower_hull(x, y)
                if len(hull) < 2:
                    break
                hx, hy = x[hull], y[hull]
                e = int(np.clip(np.searchsorted(hx, x_mean) - 1, 0, hx.size - 2))
                slope = float((hy[e + 1] - hy[e]) / (hx[e + 1] - hx[e]))
            a, b = a - slope * k_ref, b + slope
            if abs(slope) < 1e-7 * b:
                break
        if b <= 0:
            return
        # sit the line on the envelope of the newest part of the window, where it is used
        recent = T[-1] - self._anchor_ns <= T
        a += float(np.min(T[recent] - (a + b * K[recent])))
        self._a, self._b = a, b

    def _detect_drops(self) -> None:
        K, T = self._K, self._T
        now = float(T[-1])
        if T[0] < self._judged_ns and self._warm_step():
            return
        # drops are rare: if the fitted rate and the counted one disagree, the fit is still
        # settling (a burst of stale bytes at open, say), and steps mean nothing yet
        # (counted over the reads the line was fitted to, drops found so far included, so
        # that a silence not yet found does not hold back its own detection)
        j = max(1, int(np.searchsorted(T, now - self._post_ns)) - 1)
        counted_hz = (K[j] - K[0]) / max(float(T[j] - T[0]), 1.0) * 1e9
        if abs(self.rate_hz / max(counted_hz, 1e-9) - 1) > 0.02:
            self._pending = 0
            return
        r = (T - (self._a + self._b * K)) / self._b  # residuals in periods
        # How low the floor of a stretch gets depends on how the read and write cadences
        # beat: over 2 s it can sit a period above the envelope, over 8 s hardly half of one.
        # A short stretch is trusted only if, over the history, the floors of its quarters
        # all stayed within `_steady` periods of each other; else the longest one is used.
        # A silence (a disconnect) lifts the floor by far more than latency ever holds a
        # read back: that needs no long stretch to tell, and must show in the times at once.
        i_post = int(np.searchsorted(T, now - self._fast_ns))
        if T.size - i_post >= 3 and float(r[i_post:].min()) >= self._silence_ns / self._b:
            i_pre = int(np.searchsorted(T, now - 2 * self._fast_ns))
        else:
            found = self._stretch(r, now)
            if found is None:
                self._pending = 0
                return
            i_pre, i_post = found
        self._judged_ns = min(self._judged_ns, float(T[i_post]))
        # the line was fitted to reads older than the post stretch, so a fresh step sits
        # above it: with no drop the floor lands within half a period of the envelope, with
        # d drops d periods higher
        post = float(r[i_post:].min())
        d = round(post - 0.25)
        if d < 1:
            self._pending = 0
            return
        # confirm at the next update that the step persists; a silence's size is known only
        # to about a percent from a few reads, and the lower floor is the truer one
        if self._pending == 0 or abs(d - self._pending) > d // 100:
            self._pending = d
            return
        d = min(d, self._pending)
        self._pending = 0
        # the drop lies after the last read still near the old floor; shifting reads from
        # there keeps every shifted point on or above the line
        low = np.flatnonzero(r[i_pre:] < d - 0.25)
        j = i_pre + (int(low[-1]) + 1 if low.size else 0)
        self._K[j:] += d
        self._shift += d
        self.suspected_drops += d

    def _warm_step(self) -> bool:
        """Count a step taken into the fit before any stretch could be judged (True: counted).

        Until the first stretch is judged the line is fitted over everything, so a step there
        tilts it instead of showing above it (by 1.7 % for 50 samples 1 s into a 4 s span),
        and the tilted line's stretches look like a beating cadence's: judged later, the tilt
        is counted as ever more drops. So the floors of short stretches of the warm-up are
        fitted by two parallel lines, a step between them, at the split that fits best (least
        squares; a floor held up by latency is left out, as the envelope ignores it). The
        step is counted only if the lines hold three floors in four on each side within a band
        ``_steady`` periods wide (a beating cadence's floors wander by more), it is whole
        periods up, and two looks in a row agree.
        """
        K, T = self._K, self._T
        if T[-1] - self._warm_T < self._refit_ns:
            return False  # as often as the line is refitted
        self._warm_T = float(T[-1])
        r = T - (self._a + self._b * K)
        bucket = ((T - T[0]) // self._warm_chunk_ns).astype(np.int64)
        starts = _run_starts(bucket)
        counts = np.diff(np.append(starts, T.size))
        lows = np.minimum.reduceat(r, starts)
        at_low = np.flatnonzero(r == np.repeat(lows, counts))
        pick = at_low[_run_starts(bucket[at_low])]  # one per stretch
        x, y = K[pick] - K[pick[0]], r[pick]
        n = x.size
        # splits c (the step before floor c) with 2 floors or more each side, before the
        # first judged stretch (later steps are that judgement's)
        c = np.arange(2, n - 1)
        c = c[T[pick[c - 1]] < self._judged_ns]
        if c.size == 0:
            return False
        # least squares of y = a + s x + D [i >= c], for every c at once
        hn = (n - c).astype(np.float64)
        hx = np.cumsum(x[::-1])[::-1][c]
        hy = np.cumsum(y[::-1])[::-1][c]
        ones = np.ones(c.size)
        m = np.stack([np.stack([n * ones, x.sum() * ones, hn], axis=1),
                      np.stack([x.sum() * ones, (x @ x) * ones, hx], axis=1),
                      np.stack([hn, hx, hn], axis=1)], axis=1)
        v = np.stack([y.sum() * ones, (x @ y) * ones, hy], axis=1)
        try:
            beta = np.linalg.solve(m, v[..., None])[..., 0]
        except np.linalg.LinAlgError:  # floors at one index: nothing to tell
            return False
        split = int(c[np.argmin(y @ y - np.einsum("ij,ij->i", beta, v))])
        after = np.arange(n) >= split
        design = np.stack([np.ones(n), x, after.astype(np.float64)], axis=1)
        coef = beta[int(np.searchsorted(c, split))]
        for _ in range(2):  # once more without the floors that latency held up
            res = (y - design @ coef) / (self._b + coef[1])
            near = np.abs(res) < self._steady / 2
            if near[~after].mean() < 0.75 or near[after].mean() < 0.75:
                self._warm_pending = None
                return False
            coef = np.linalg.lstsq(design[near], y[near], rcond=None)[0]
        a0, slope, step = (float(v) for v in coef)
        b = self._b + slope
        d = round(step / b)
        if d < 1 or abs(step / b - d) > 0.25:
            self._warm_pending = None
            return False
        where = float(T[pick[split - 1]])
        if self._warm_pending != (d, where):
            self._warm_pending = (d, where)
            return False
        self._warm_pending = None
        # the step lies between the floors either side of the split, after the last read
        # there still near the floor before it (the line put on that floor)
        i0, i1 = int(pick[split - 1]), int(pick[split])
        rp = (r[i0:i1] - (a0 + slope * (K[i0:i1] - K[pick[0]]))) / b
        low = np.flatnonzero(rp - rp[0] < d - 0.25)
        j = i0 + int(low[-1]) + 1
        self._K[j:] += d
        self._shift += d
        self.suspected_drops += d
        self._last_fit_T = -np.inf  # refit at once: the line was tilted by the step
        return True

    def _stretch(self, r: FloatArray, now: float) -> tuple[int, int] | None:
        """Start of the pre and of the post stretch to judge a step by (None: not yet)."""
        T = self._T
        post_ns = self._posts_ns[-1]
        for cand in self._posts_ns[:-1]:
            # the history ends before the stretch ahead of the post one, so that a drop
            # between them does not spoil it
            # the quarters' edges, then the history's end (now - 2 cand, the last one)
            edges = now - 2 * cand - 0.25 * cand * self._quarter_steps
            if edges[0] < T[0]:
                break
            idx = np.searchsorted(T, edges)
            at = idx.tolist()  # a few numbers: plain Python beats numpy's set-up
            if any(b - a < 2 for a, b in itertools.pairwise(at)):
                continue
            floors = np.minimum.reduceat(r[: idx[-1]], idx[:-1])
            if float(floors.max() - floors.min()) < self._steady:
                post_ns = cand
                break
        i_post = int(np.searchsorted(T, now - post_ns))
        i_pre = int(np.searchsorted(T, now - 2 * post_ns))
        # the line's slope is known only as well as the floors over its span allow; it is
        # carried over the post stretch, so that span must be long against it
        if now - (1 + self._lever) * post_ns < T[0] or T.size - i_post < 3 or i_post - i_pre < 3:
            return None
        self._post_ns = post_ns
        return i_pre, i_post
