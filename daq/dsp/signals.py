"""Signal primitives: vertical acceleration of a patch, drive frequency, lock-in amplitude.

Pure numpy/scipy, no I/O: used on live data (the runner's frequency lock and exposure guard,
the live dashboard) and by the session analysis.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

#: Standard gravity, m/s²: the one definition of g in the house.
G_M_S2 = 9.80665

FloatArray = NDArray[np.float64]


def vertical_acceleration(
    ax: ArrayLike, ay: ArrayLike, az: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Vertical acceleration of a patch sensor of unknown mounting, gravity removed.

    ``ax, ay, az`` are in g. The gravity direction is the mean of the three axes over the
    record; the axes are projected on it. The static part removed is the measured mean of the
    projection (nominally 1 g) rather than exactly 1 g, so that a sensor offset does not leak
    into the ratio-of-maxima estimator.

    Returns ``(a_vert_m_s2, gravity_unit)``: the vertical acceleration in m/s² (positive up,
    i.e. against gravity) and the unit gravity vector in sensor axes.
    """
    acc = np.stack([np.asarray(ax, np.float64), np.asarray(ay, np.float64),
                    np.asarray(az, np.float64)])
    g_vec = acc.mean(axis=1)
    norm = float(np.linalg.norm(g_vec))
    if not np.isfinite(norm) or norm < 1e-6:
        raise ValueError("no gravity direction: the record's mean acceleration is zero")
    unit = g_vec / norm
    proj = unit @ acc
    return (proj - proj.mean()) * G_M_S2, unit


def _dot(a: FloatArray, b: FloatArray) -> float:
    # einsum, not BLAS: on a loaded machine OpenBLAS's thread pool made a 13 k-element dot
    # erratically 100-1000x slower.
    return float(np.einsum("i,i->", a, b))


def _lockin_ls(x: FloatArray, t_s: FloatArray, f_hz: float) -> tuple[float, float, float]:
    """Least-squares fit x ≈ a cos ωt + b sin ωt + c; returns (a, b, residual sum of squares).

    Solved through the 3×3 normal equations: a tall lstsq costs ~10× more, and this runs in
    the inner loop of ``drive_frequency``.
    """
    return _lockin_fit(x, *_lockin_design(t_s, f_hz))


def _lockin_design(t_s: FloatArray, f_hz: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """cos ωt, sin ωt and the normal equations' matrix of the fit (of every signal on t_s)."""
    w = 2.0 * np.pi * f_hz * t_s
    c, s = np.cos(w), np.sin(w)
    n = float(t_s.size)
    sc, ss = float(c.sum()), float(s.sum())
    cs = _dot(c, s)
    gram = np.array([[_dot(c, c), cs, sc], [cs, _dot(s, s), ss], [sc, ss, n]])
    return c, s, gram


def _lockin_fit(x: FloatArray, c: FloatArray, s: FloatArray,
                gram: FloatArray) -> tuple[float, float, float]:
    rhs = np.array([_dot(c, x), _dot(s, x), float(x.sum())])
    coef = np.linalg.solve(gram, rhs)
    rss = _dot(x, x) - float(np.einsum("i,i->", coef, rhs))
    return float(coef[0]), float(coef[1]), rss


def lockin_complex(x: ArrayLike, t_s: ArrayLike, f_hz: float) -> complex:
    """Complex amplitude ``A·e^{iφ}`` of ``x ≈ A cos(2π f t + φ) + offset`` (least squares)."""
    return lockin_complexes([x], t_s, f_hz)[0]


def lockin_complexes(xs: Iterable[ArrayLike], t_s: ArrayLike, f_hz: float) -> list[complex]:
    """``lockin_complex`` of each of ``xs`` on the one time base: the sines are made once."""
    ta = np.asarray(t_s, np.float64)
    design = _lockin_design(ta, f_hz)
    out = []
    for x in xs:
        xa = np.asarray(x, np.float64)
        a, b, _ = _lockin_fit(xa - xa.mean(), *design)
        out.append(complex(a, -b))
    return out


def lockin(x: ArrayLike, t_s: ArrayLike, f_hz: float) -> tuple[float, float]:
    """Lock-in (least-squares sine fit) at ``f_hz``: ``(amplitude, phase_rad)``.

    Model ``x(t) ≈ A cos(2π f t + φ) + offset`` with ``t_s`` in seconds; ``A`` is in the units of
    ``x``. Unbiased under broadband noise and rejects harmonics over whole cycles.
    """
    z = lockin_complex(x, t_s, f_hz)
    return abs(z), float(np.angle(z))


def drive_frequency(x: ArrayLike, fs_hz: float, *, fmin_hz: float = 0.3) -> float:
    """Dominant sinusoid frequency of ``x`` (sampled at ``fs_hz``), in Hz.

    Coarse: peak of the Hann-windowed, 4× zero-padded spectrum above ``fmin_hz``. Refined: the
    frequency minimising the sine-fit residual within ±1 record bin, which is far
    finer than the FFT bin (≈ 1e-4 Hz on a 30 s record).
    """
    xa = np.asarray(x, np.float64)
    n = xa.size
    if n < 16:
        raise ValueError("too few samples to measure a frequency")
    xa = xa - xa.mean()
    nfft = 1 << int(np.ceil(np.log2(4 * n)))
    spec = np.abs(np.fft.rfft(xa * np.hanning(n), nfft))
    freqs = np.fft.rfftfreq(nfft, 1.0 / fs_hz)
    spec[freqs < fmin_hz] = 0.0
    k = int(np.argmax(spec))
    f0 = float(freqs[k])
    df = fs_hz / nfft * 4  # one bin of the unpadded record
    # The fit runs on block means (≥ 40 samples per cycle left): ~q× cheaper per evaluation.
    # Averaging keeps the noise's information, and the small gain and delay it gives the
    # sine are the same at every nearby frequency, so the minimum does not move.
    q = max(1, min(int(fs_hz / (40.0 * max(f0, fmin_hz))), n // 256))
    m = n // q
    xd = xa[: m * q].reshape(m, q).mean(axis=1)
    t = (np.arange(m) * q + (q - 1) / 2.0) / fs_hz
    t = t - t.mean()
    res = minimize_scalar(lambda f: _lockin_ls(xd, t, float(f))[2],
                          bounds=(max(f0 - df, 1e-3), f0 + df), method="bounded",
                          options={"xatol": 1e-6})
    return float(res.x)


def whole_cycles(n: int, fs_hz: float, f_hz: float) -> int:
    """Largest sample count ≤ ``n`` spanning a whole number of cycles of ``f_hz`` (≥ 1 cycle)."""
    per = fs_hz / f_hz
    cycles = int(np.floor(n / per))
    if cycles < 1:
        return n
    return round(cycles * per)


def rms(x: ArrayLike) -> float:
    """Root mean square of ``x`` (units of ``x``)."""
    xa = np.asarray(x, np.float64)
    return float(np.sqrt(np.mean(xa * xa)))
