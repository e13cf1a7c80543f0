"""ISO 2631-1 whole-body frequency weighting (Wk, Wd) and exposure metrics.

The weighting is built from the four analogue sections of the standard and applied two ways:

- ``wk_weight`` multiplies the record's spectrum by the analogue response: exact magnitude and
  phase at every frequency of the record's DFT. It weights the record as a meter switched on at
  its first sample would (blockwise, so a 3 h record stays cheap), so its first ``SETTLE_S``
  carry the filter's start-up transient; nothing after them does.
- ``steady_weight`` weights a steady window of a periodic drive as one period of it (its whole
  cycles, resampled onto exactly those cycles): the steady-state response, with no transient at
  all, whatever came before the window.
- ``WeightingFilter`` is the bilinear transform of the analogue filter, prewarped so that its
  response equals the analogue one exactly at ``prewarp_hz``; it runs chunk by chunk with its
  state carried over (the live exposure guard), so chunks add no transients.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import fft

FloatArray = NDArray[np.float64]

#: EU Directive 2002/44/EC, whole body.
A8_ACTION_M_S2 = 0.5
A8_LIMIT_M_S2 = 1.15
VDV_ACTION = 9.1  #: m/s^1.75
VDV_LIMIT = 21.0  #: m/s^1.75

#: Seconds after which the weighting's start-up transient is below 1e-6 of its input (s): the
#: slowest pole, the 0.4 Hz high-pass (Q = 1/√2), decays as exp(-1.78 t).
SETTLE_S = 8.0
#: Samples per FFT block of a long record (overlap-save).
_BLOCK = 1 << 20


@dataclass(frozen=True)
class Weighting:
    """Parameters of an ISO 2631-1 weighting (frequencies in Hz)."""

    f1: float
    f2: float
    f3: float
    f4: float
    q4: float
    f5: float | None = None
    q5: float | None = None
    f6: float | None = None
    q6: float | None = None
    k: float = 1.0

    @property
    def step(self) -> tuple[float, float, float, float] | None:
        """``(f5, q5, f6, q6)`` of the upward step ``Hs`` (Wk has one), or None (Wd)."""
        if self.f5 is None or self.q5 is None or self.f6 is None or self.q6 is None:
            return None
        return self.f5, self.q5, self.f6, self.q6


WK = Weighting(f1=0.4, f2=100.0, f3=12.5, f4=12.5, q4=0.63, f5=2.37, q5=0.91, f6=3.35, q6=0.91)
WD = Weighting(f1=0.4, f2=100.0, f3=2.0, f4=2.0, q4=0.63)
WEIGHTINGS = {"k": WK, "d": WD}


def weighting_response(f_hz: ArrayLike, weighting: str = "k") -> NDArray[np.complex128]:
    """Complex analogue response ``W(j 2π f)`` of the weighting at ``f_hz`` (0 at DC)."""
    w = WEIGHTINGS[weighting]
    f = np.asarray(f_hz, np.float64)
    s = 2j * np.pi * f
    with np.errstate(divide="ignore", invalid="ignore"):
        w1, w2, w3, w4 = (2 * np.pi * x for x in (w.f1, w.f2, w.f3, w.f4))
        hh = s**2 / (s**2 + np.sqrt(2) * w1 * s + w1**2)
        hl = w2**2 / (s**2 + np.sqrt(2) * w2 * s + w2**2)
        ht = w.k * (1 + s / w3) / (1 + s / (w.q4 * w4) + (s / w4) ** 2)
        h = hh * hl * ht
        if w.step is not None:
            f5, q5, f6, q6 = w.step
            w5, w6 = 2 * np.pi * f5, 2 * np.pi * f6
            hs = ((1 + s / (q5 * w5) + (s / w5) ** 2)
                  / (1 + s / (q6 * w6) + (s / w6) ** 2) * (w5 / w6) ** 2)
            h = h * hs
    return np.asarray(h, np.complex128)


def wk_magnitude(f_hz: ArrayLike) -> FloatArray:
    """|Wk| at ``f_hz`` (dimensionless)."""
    return np.abs(weighting_response(f_hz, "k"))


def wk_weight(x_m_s2: ArrayLike, fs_hz: float, *, weighting: str = "k") -> FloatArray:
    """Frequency-weighted acceleration ``aw(t)`` of ``x_m_s2`` sampled at ``fs_hz`` (m/s²).

    The spectrum is multiplied by the analogue response (``weighting_response``), the record
    weighted as by a meter switched on at its first sample (the input is zero before it): the
    first ``SETTLE_S`` of the output carry the start-up transient, nothing after them does.
    Long records are weighted in blocks of about ``_BLOCK`` samples, each with ``SETTLE_S`` of
    the record before and after it (the second for the response's small non-causal ringing:
    the analogue response is not real at the Nyquist frequency), which gives the output of one
    FFT of the whole record.
    """
    x = np.asarray(x_m_s2)
    n = x.size
    if n == 0:
        return np.zeros(0)
    lead = trail = math.ceil(SETTLE_S * fs_hz)
    need = n + lead + trail
    nfft = (1 << math.ceil(math.log2(need)) if need <= _BLOCK  # one FFT of the whole
            else max(_BLOCK, 1 << math.ceil(math.log2(4 * (lead + trail)))))
    resp = weighting_response(np.fft.rfftfreq(nfft, 1.0 / fs_hz), weighting)
    resp[0] = 0.0
    step = nfft - lead - trail
    out = np.empty(n)
    buf = np.empty(nfft)
    for s in range(0, n, step):
        lo, hi = s - lead, min(n, s + step + trail)
        buf[:] = 0.0
        buf[max(0, -lo):max(0, -lo) + hi - max(lo, 0)] = x[max(lo, 0):hi]
        y = np.fft.irfft(np.fft.rfft(buf) * resp, nfft)
        m = min(step, n - s)
        out[s:s + m] = y[lead:lead + m]
    return out


def steady_weight(x_m_s2: ArrayLike, fs_hz: float, f_hz: float, *,
                  weighting: str = "k") -> tuple[FloatArray, float]:
    """Steady-state weighting of a window of a drive at ``f_hz``: ``(aw, fs_of_aw)``.

    The window (sampled at ``fs_hz`` from its first sample) is cut to its whole cycles of
    ``f_hz``, resampled linearly onto exactly those cycles (so that the period closes: a whole
    number of cycles is rarely a whole number of samples), and weighted as one period of a
    periodic signal. No start-up transient reaches ``aw``; its sample rate is ``fs_of_aw``
    (``fs_hz`` or a little above: the sample count is rounded up to a fast FFT length). For a
    pure sine its r.m.s., VDV and crest factor are the steady state's to better than 0.01 %.
    """
    x = np.asarray(x_m_s2, np.float64)
    cycles = math.floor((x.size - 1) * f_hz / fs_hz + 1e-9)
    if cycles < 1:
        raise ValueError(f"the window holds no whole cycle of {f_hz:g} Hz")
    period_s = cycles / f_hz
    n = fft.next_fast_len(max(2, round(period_s * fs_hz)), real=True)  # a fast FFT length
    fs_new = n / period_s
    xs = np.interp(np.arange(n) / fs_new, np.arange(x.size) / fs_hz, x)
    spec = np.fft.rfft(xs)
    spec *= weighting_response(np.fft.rfftfreq(n, 1.0 / fs_new), weighting)
    spec[0] = 0.0
    return np.fft.irfft(spec, n), fs_new


def weighting_zpk(weighting: str = "k") -> tuple[NDArray[np.complex128],
                                                  NDArray[np.complex128], float]:
    """Zeros, poles (rad/s) and gain of the analogue weighting (equal to ``weighting_response``)."""
    w = WEIGHTINGS[weighting]

    def quad(w0: float, q: float) -> list[complex]:
        return [complex(r) for r in np.roots([1.0, w0 / q, w0 * w0])]

    w1, w2, w3, w4 = (2 * np.pi * x for x in (w.f1, w.f2, w.f3, w.f4))
    zeros: list[complex] = [0j, 0j, complex(-w3)]  # high-pass: s²; transition: (s + ω3)
    poles = quad(w1, 1 / np.sqrt(2)) + quad(w2, 1 / np.sqrt(2)) + quad(w4, w.q4)
    gain = w.k * w2**2 * w4**2 / w3  # low-pass ω2², transition K ω4²/ω3
    if w.step is not None:  # the upward step: numerator and denominator both monic here
        f5, q5, f6, q6 = w.step
        zeros += quad(2 * np.pi * f5, q5)
        poles += quad(2 * np.pi * f6, q6)
    return np.array(zeros), np.array(poles), float(gain)


def weighting_sos(fs_hz: float, weighting: str = "k", prewarp_hz: float = 5.0) -> FloatArray:
    """Second-order sections of the digital weighting filter at ``fs_hz``.

    Bilinear transform prewarped at ``prewarp_hz``: ``s = ωp / tan(ωp / 2fs) · (z − 1)/(z + 1)``
    maps the digital frequency ``prewarp_hz`` onto the analogue one, so the digital response
    equals the analogue response there exactly (to rounding). Elsewhere the frequency axis is
    compressed as ``tan``: at 1.6 kHz, prewarped at 5 Hz, the response is within 1e-4 of the
    analogue one over 0.5-5.5 Hz and within 1e-3 up to 20 Hz.
    """
    from scipy import signal  # the on-line filter only: the analysis does without it

    z, p, k = weighting_zpk(weighting)
    wp = 2 * np.pi * prewarp_hz
    fs_warped = wp / (2 * np.tan(wp / (2 * fs_hz)))  # bilinear_zpk uses s = 2·fs·(z-1)/(z+1)
    zd, pd, kd = signal.bilinear_zpk(z, p, k, fs_warped)
    return signal.zpk2sos(zd, pd, kd)  # type: ignore[no-any-return]


class WeightingFilter:
    """The digital weighting (``weighting_sos``) run chunk by chunk, its state carried over.

    The first chunk starts the filter settled on its first value (a constant input gives 0), so
    an offset adds no transient; a sine arriving from rest rings in as it would on a meter.
    """

    def __init__(self, fs_hz: float, weighting: str = "k", prewarp_hz: float = 5.0) -> None:
        self.fs_hz = fs_hz
        self.sos = weighting_sos(fs_hz, weighting, prewarp_hz)
        self._zi: FloatArray | None = None

    def __call__(self, x: ArrayLike) -> FloatArray:
        """Weighted ``x`` (m/s²), continuing from the previous chunk."""
        from scipy import signal

        xa = np.asarray(x, np.float64)
        if xa.size == 0:
            return xa
        if self._zi is None:
            self._zi = signal.sosfilt_zi(self.sos) * xa[0]
        y, self._zi = signal.sosfilt(self.sos, xa, zi=self._zi)
        return y  # type: ignore[no-any-return]


def weighted_rms(aw: ArrayLike) -> float:
    """r.m.s. of a weighted acceleration ``aw`` (m/s²)."""
    a = np.asarray(aw, np.float64)
    return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")


def vdv(aw: ArrayLike, fs_hz: float) -> float:
    """Vibration dose value ``(∫ aw⁴ dt)^(1/4)`` in m/s^1.75."""
    a = np.asarray(aw, np.float64)
    return float((np.sum(a**4) / fs_hz) ** 0.25)


def vdv_total(vdvs: ArrayLike) -> float:
    """Total VDV of several exposures, ``(Σ VDV_i⁴)^(1/4)`` in m/s^1.75."""
    v = np.asarray(vdvs, np.float64)
    return float(np.sum(v**4) ** 0.25)


def crest_factor(aw: ArrayLike) -> float:
    """Crest factor ``max|aw| / rms(aw)`` (√2 for a pure sine)."""
    a = np.asarray(aw, np.float64)
    r = weighted_rms(a)
    return float(np.max(np.abs(a)) / r) if r > 0 else float("nan")


def running_rms(aw: ArrayLike, fs_hz: float, window_s: float = 1.0) -> FloatArray:
    """Running r.m.s. over ``window_s`` (linear integration, one value per full window), m/s²."""
    a = np.asarray(aw, np.float64)
    n = max(1, round(window_s * fs_hz))
    if a.size < n:
        return np.array([weighted_rms(a)]) if a.size else np.empty(0)
    c = np.concatenate([[0.0], np.cumsum(a * a)])
    out: FloatArray = np.sqrt(np.maximum(c[n:] - c[:-n], 0.0) / n)
    return out


def mtvv(aw: ArrayLike, fs_hz: float, window_s: float = 1.0) -> float:
    """Maximum transient vibration value: the maximum of the running r.m.s. (m/s²)."""
    r = running_rms(aw, fs_hz, window_s)
    return float(r.max()) if r.size else float("nan")


def a8(aw_rms_m_s2: float, exposure_s: float) -> float:
    """Daily exposure ``A(8) = aw · sqrt(T / 8 h)`` in m/s²."""
    return float(aw_rms_m_s2 * np.sqrt(exposure_s / (8 * 3600.0)))
