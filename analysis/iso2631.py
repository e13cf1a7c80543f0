"""ISO 2631-1 whole-body frequency weighting (Wk, Wd) and exposure metrics.

The weighting is built from the four analogue sections of the standard and applied either in
the frequency domain (exact magnitude and phase at every frequency; the default for records)
or as a bilinear-transformed IIR filter (for streaming chunks).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal

FloatArray = NDArray[np.float64]

#: EU Directive 2002/44/EC, whole body.
A8_ACTION_M_S2 = 0.5
A8_LIMIT_M_S2 = 1.15
VDV_ACTION = 9.1  #: m/s^1.75
VDV_LIMIT = 21.0  #: m/s^1.75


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
        if w.f5 is not None and w.f6 is not None and w.q5 is not None and w.q6 is not None:
            w5, w6 = 2 * np.pi * w.f5, 2 * np.pi * w.f6
            hs = ((1 + s / (w.q5 * w5) + (s / w5) ** 2)
                  / (1 + s / (w.q6 * w6) + (s / w6) ** 2) * (w5 / w6) ** 2)
            h = h * hs
    return np.asarray(h, np.complex128)


def wk_magnitude(f_hz: ArrayLike) -> FloatArray:
    """|Wk| at ``f_hz`` (dimensionless)."""
    return np.abs(weighting_response(f_hz, "k"))


def wk_weight(x_m_s2: ArrayLike, fs_hz: float, *, weighting: str = "k",
              method: str = "fft") -> FloatArray:
    """Frequency-weighted acceleration ``aw(t)`` of ``x_m_s2`` sampled at ``fs_hz`` (m/s²).

    ``method="fft"`` multiplies the spectrum by the analogue response (the record is padded
    with zeros to its own length, so wrap-around is small); ``"iir"`` runs the bilinear
    transform (prewarped at 5 Hz) of the analogue filter, as a causal filter would on-line.
    """
    x = np.asarray(x_m_s2, np.float64)
    if method == "iir":
        return signal.sosfilt(weighting_sos(fs_hz, weighting), x)  # type: ignore[no-any-return]
    if method != "fft":
        raise ValueError(f"unknown method {method!r} (fft or iir)")
    n = x.size
    nfft = 1 << int(np.ceil(np.log2(max(2 * n, 2))))
    spec = np.fft.rfft(x, nfft)
    spec *= weighting_response(np.fft.rfftfreq(nfft, 1.0 / fs_hz), weighting)
    spec[0] = 0.0
    return np.fft.irfft(spec, nfft)[:n]


def weighting_sos(fs_hz: float, weighting: str = "k", prewarp_hz: float = 5.0) -> FloatArray:
    """Second-order sections of the digital weighting filter at ``fs_hz``."""
    w = WEIGHTINGS[weighting]
    # Prewarping: the frequency axis is scaled so the digital response equals the analogue
    # one exactly at prewarp_hz, in the band that matters for whole-body vibration.
    wp = 2 * np.pi * prewarp_hz
    warp = wp / (2 * fs_hz * np.tan(wp / (2 * fs_hz)))
    zeros: list[complex] = []
    poles: list[complex] = []

    def quad(w0: float, q: float) -> list[complex]:
        return list(np.roots([1.0, w0 / q, w0 * w0]))

    w1, w2, w3, w4 = (2 * np.pi * x for x in (w.f1, w.f2, w.f3, w.f4))
    zeros += [0.0, 0.0]
    poles += quad(w1, 1 / np.sqrt(2))
    poles += quad(w2, 1 / np.sqrt(2))
    zeros += [-w3]
    poles += quad(w4, w.q4)
    if w.f5 is not None and w.f6 is not None and w.q5 is not None and w.q6 is not None:
        zeros += quad(2 * np.pi * w.f5, w.q5)
        poles += quad(2 * np.pi * w.f6, w.q6)
    z = np.array(zeros) * warp
    p = np.array(poles) * warp
    # Gain so that the analogue zpk matches weighting_response at a reference frequency.
    f_ref = 5.0
    s_ref = 2j * np.pi * f_ref * warp
    raw = np.prod(s_ref - z) / np.prod(s_ref - p)
    k = abs(weighting_response(f_ref, weighting)) / abs(raw)
    zd, pd, kd = signal.bilinear_zpk(z, p, float(k), fs_hz)
    return signal.zpk2sos(zd, pd, kd)  # type: ignore[no-any-return]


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
