"""Frequency response of the 4-DOF model: ``H(s) = A(s)⁻¹ (Bk + s Bc)`` for all four masses.

Everything is vectorised over frequencies and over batches of parameter sets: the 4×4 systems
are assembled as one ``(..., 4, 4)`` array and solved by one batched ``np.linalg.solve``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TypeAlias

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from analysis.model.params import (
    PARAM_NAMES,
    POSTURES,
    ModelParams,
    ModelPosture,
    get_posture,
    nominal_parameters,
)

#: A parameter set, a list of them, or a mapping of names to broadcastable arrays (a batch;
#: names left out take their nominal values).
ParamsLike: TypeAlias = ModelParams | Sequence[ModelParams] | Mapping[str, ArrayLike]
FloatArray: TypeAlias = NDArray[np.float64]
ComplexArray: TypeAlias = NDArray[np.complex128]

#: The frequency band of the study, Hz, and the grid step used to find peaks, Hz.
F_MIN_HZ = 1.0
F_MAX_HZ = 20.0
STEP_HZ = 0.01

# Systems solved per np.linalg.solve call: bounds the memory of the (..., 4, 4) stack (~40 MB).
_CHUNK = 150_000


def study_frequencies(
    f_min_hz: float = F_MIN_HZ, f_max_hz: float = F_MAX_HZ, step_hz: float = STEP_HZ
) -> FloatArray:
    """The frequency grid ``f_min_hz..f_max_hz`` (inclusive) with spacing ``step_hz``, Hz."""
    n = round((f_max_hz - f_min_hz) / step_hz) + 1
    return np.linspace(f_min_hz, f_min_hz + (n - 1) * step_hz, n)


def laplace(freqs_hz: FloatArray) -> ComplexArray:
    """The Laplace variable ``s = j 2π f`` (rad/s) at frequencies in Hz."""
    return np.asarray(2j * np.pi * np.asarray(freqs_hz, dtype=np.float64), dtype=np.complex128)


def param_arrays(params: ParamsLike) -> dict[str, FloatArray]:
    """Every parameter as a float array of one common batch shape (``()`` for a single set)."""
    if isinstance(params, ModelParams):
        return {n: np.asarray(getattr(params, n), dtype=np.float64) for n in PARAM_NAMES}
    if isinstance(params, Mapping):
        unknown = set(params) - set(PARAM_NAMES)
        if unknown:
            raise ValueError(f"unknown model parameter(s) {', '.join(sorted(unknown))}")
        base = nominal_parameters()
        raw = [np.asarray(params.get(n, getattr(base, n)), dtype=np.float64) for n in PARAM_NAMES]
        return dict(zip(PARAM_NAMES, np.broadcast_arrays(*raw), strict=True))
    items = list(params)
    if not all(isinstance(p, ModelParams) for p in items):
        raise TypeError("a parameter batch must be ModelParams, a list of them, or a mapping")
    return {n: np.array([getattr(p, n) for p in items], dtype=np.float64) for n in PARAM_NAMES}


def assemble(
    p: Mapping[str, FloatArray], mask: Sequence[float], s: ComplexArray
) -> tuple[ComplexArray, ComplexArray]:
    """``A(s) = s²M + sC + K`` and ``Bk + s Bc`` of shapes ``broadcast(p, s) + (4, 4)``/``(4,)``.

    ``mask`` (three 0/1 values) switches the backrest contacts of masses 1..3 on or off.
    """
    z = {n: p[f"k{n}"] + s * p[f"c{n}"] for n in ("12", "23", "34", "24", "40")}
    z10, z20, z30 = ((p[f"k{i}0"] + s * p[f"c{i}0"]) * mask[i - 1] for i in (1, 2, 3))
    s2 = s * s
    shape = np.broadcast_shapes(np.shape(s), *(np.shape(a) for a in p.values()))
    A = np.zeros((*shape, 4, 4), dtype=np.complex128)
    A[..., 0, 0] = s2 * p["m1"] + z["12"] + z10
    A[..., 1, 1] = s2 * p["m2"] + z["12"] + z["23"] + z["24"] + z20
    A[..., 2, 2] = s2 * p["m3"] + z["23"] + z["34"] + z30
    A[..., 3, 3] = s2 * p["m4"] + z["24"] + z["34"] + z["40"]
    for (i, j), link in {(0, 1): "12", (1, 2): "23", (1, 3): "24", (2, 3): "34"}.items():
        A[..., i, j] = A[..., j, i] = -z[link]
    b = np.zeros((*shape, 4), dtype=np.complex128)
    for i, zi in enumerate((z10, z20, z30, z["40"])):
        b[..., i] = zi
    return A, b


def _solve(p: Mapping[str, FloatArray], mask: Sequence[float], s: ComplexArray) -> ComplexArray:
    """Response of all masses, shape ``broadcast(p, s) + (4,)``; ``s`` is the Laplace variable."""
    A, b = assemble(p, mask, s)
    shape = A.shape[:-2]
    flat_A, flat_b = A.reshape(-1, 4, 4), b.reshape(-1, 4, 1)
    out = np.empty((flat_A.shape[0], 4), dtype=np.complex128)
    for start in range(0, flat_A.shape[0], _CHUNK):
        sl = slice(start, start + _CHUNK)
        out[sl] = np.linalg.solve(flat_A[sl], flat_b[sl])[..., 0]
    return out.reshape(*shape, 4)


def frequency_response(
    params: ParamsLike, posture: str | ModelPosture, freqs_hz: ArrayLike
) -> ComplexArray:
    """Complex seat-to-mass transmissibility of all four masses.

    ``params`` is one ``ModelParams``, a list of them, or a mapping of names to arrays (a batch
    of any shape). Returns shape ``batch_shape + (n_freqs, 4)``; the last axis is mass 1 (head),
    2 (chest), 3 (waist), 4 (hips). Frequencies in Hz.
    """
    f = np.asarray(freqs_hz, dtype=np.float64)
    if f.ndim != 1:
        raise ValueError("freqs_hz must be one-dimensional")
    p = {n: a[..., None] for n, a in param_arrays(params).items()}
    return _solve(p, get_posture(posture).mask(), laplace(f))


def stht(params: ParamsLike, posture: str | ModelPosture, freqs_hz: ArrayLike) -> ComplexArray:
    """Complex seat-to-head transmissibility (head row of ``frequency_response``).

    Shape ``batch_shape + (n_freqs,)``; its modulus is STHT, its angle the phase in rad.
    """
    return frequency_response(params, posture, freqs_hz)[..., 0]


def head_transmissibility(
    params: ModelParams,
) -> Callable[[str, NDArray[np.float64]], NDArray[np.complex128]]:
    """A function ``(posture, freqs_hz) -> complex head/seat response`` for the simulated rig."""

    def transmissibility(posture: str, freqs_hz: NDArray[np.float64]) -> NDArray[np.complex128]:
        f = np.asarray(freqs_hz, dtype=np.float64)
        return stht(params, posture, f.ravel()).reshape(f.shape)

    return transmissibility


_INV_PHI = (np.sqrt(5.0) - 1.0) / 2.0


def golden_max(
    fun: Callable[[FloatArray], FloatArray], lo: FloatArray, hi: FloatArray, iterations: int = 32
) -> tuple[FloatArray, FloatArray]:
    """Element-wise golden-section search for the maximum of ``fun`` on ``[lo, hi]``.

    ``fun`` maps an array of abscissae (shape of ``lo``) to values of the same shape, so a whole
    batch of brackets is refined at once. Returns ``(x_at_max, max_value)``. After ``n``
    iterations the bracket has shrunk by ``0.618**n``.
    """
    a, b = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    c, d = b - _INV_PHI * (b - a), a + _INV_PHI * (b - a)
    fc, fd = fun(c), fun(d)
    for _ in range(iterations):
        left = fc > fd  # the maximum lies in [a, d]
        a, b = np.where(left, a, c), np.where(left, d, b)
        x = np.where(left, b - _INV_PHI * (b - a), a + _INV_PHI * (b - a))
        fx = fun(x)
        c, d, fc, fd = (
            np.where(left, x, d),
            np.where(left, c, x),
            np.where(left, fx, fd),
            np.where(left, fc, fx),
        )
    best = fc > fd
    return np.where(best, c, d), np.where(best, fc, fd)


@dataclass(frozen=True)
class Resonance:
    """The peak of a transmissibility curve: ``peak`` (ratio) at ``resonance_hz`` (Hz)."""

    peak: float
    resonance_hz: float


def curve_peak(freqs_hz: ArrayLike, magnitude: ArrayLike) -> Resonance:
    """Peak of a sampled curve, refined between grid points by a parabola through the maximum.

    For measured curves, where no model can be re-evaluated. Frequencies in Hz; the grid may be
    uneven (the parabola is fitted in the three nearest samples' own abscissae).
    """
    f = np.asarray(freqs_hz, dtype=np.float64)
    m = np.asarray(magnitude, dtype=np.float64)
    if f.ndim != 1 or f.shape != m.shape or f.size == 0:
        raise ValueError("freqs_hz and magnitude must be 1-D arrays of the same non-zero length")
    i = int(np.argmax(m))
    if i == 0 or i == f.size - 1:
        return Resonance(float(m[i]), float(f[i]))
    coeffs = np.polyfit(f[i - 1 : i + 2] - f[i], m[i - 1 : i + 2], 2)
    if coeffs[0] >= 0:
        return Resonance(float(m[i]), float(f[i]))
    x = float(np.clip(-coeffs[1] / (2 * coeffs[0]), f[i - 1] - f[i], f[i + 1] - f[i]))
    return Resonance(float(np.polyval(coeffs, x)), float(f[i] + x))


def refine_peaks(
    p: Mapping[str, FloatArray], posture: ModelPosture, freqs_hz: FloatArray, magnitude: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Refine the grid maxima of a batch of model STHT curves by re-evaluating the model.

    ``p`` holds batch-shaped parameter arrays, ``magnitude`` is ``batch + (n_freqs,)`` sampled at
    ``freqs_hz``. Golden-section search in the bracket of the neighbouring grid points, to
    ~1e-8 Hz. Returns ``(peak, resonance_hz)`` arrays of the batch shape.
    """
    i = np.argmax(magnitude, axis=-1)
    lo = freqs_hz[np.maximum(i - 1, 0)]
    hi = freqs_hz[np.minimum(i + 1, freqs_hz.size - 1)]
    mask = posture.mask()

    def head(f: FloatArray) -> FloatArray:
        return np.abs(_solve(p, mask, laplace(f))[..., 0])

    f_best, peak = golden_max(head, lo, hi)
    grid_peak = np.take_along_axis(magnitude, i[..., None], axis=-1)[..., 0]
    # The refined value can only improve on the grid; keep the grid point if rounding says not.
    better = peak >= grid_peak
    return np.where(better, peak, grid_peak), np.where(better, f_best, freqs_hz[i])


def find_resonance(
    params: ModelParams,
    posture: str | ModelPosture,
    f_min_hz: float = F_MIN_HZ,
    f_max_hz: float = F_MAX_HZ,
    step_hz: float = STEP_HZ,
) -> Resonance:
    """Peak STHT of the model over ``f_min_hz..f_max_hz`` and its frequency (Hz), refined."""
    post = get_posture(posture)
    f = study_frequencies(f_min_hz, f_max_hz, step_hz)
    mag = np.abs(stht(params, post, f))
    peak, res = refine_peaks(param_arrays(params), post, f, mag)
    return Resonance(float(peak), float(res))


@dataclass(frozen=True)
class PostureRow:
    """One posture's peak STHT, resonance (Hz) and peak reduction vs a0 (%)."""

    posture: str
    label: str
    peak: float
    resonance_hz: float
    reduction_pct: float


@dataclass(frozen=True)
class PostureTable:
    """The posture comparison of ``docs/model.md`` question 1."""

    rows: list[PostureRow]
    params: ModelParams = field(default_factory=nominal_parameters)

    def to_records(self) -> list[dict[str, float | str]]:
        """Rows as dicts with keys ``posture, peak, resonance_hz, reduction_pct``."""
        return [
            {
                "posture": r.posture,
                "peak": r.peak,
                "resonance_hz": r.resonance_hz,
                "reduction_pct": r.reduction_pct,
            }
            for r in self.rows
        ]

    def to_pandas(self) -> pd.DataFrame:
        """One row per posture: posture, label, peak, resonance_hz, reduction_pct."""
        return pd.DataFrame([r.__dict__ for r in self.rows])


def posture_table(
    params: ModelParams | None = None,
    postures: Sequence[str] | None = None,
    f_min_hz: float = F_MIN_HZ,
    f_max_hz: float = F_MAX_HZ,
    step_hz: float = STEP_HZ,
) -> PostureTable:
    """Peak, resonance (Hz) and reduction ``100 (1 - peak/peak_a0)`` (%) for each posture."""
    p = params or nominal_parameters()
    names = list(postures) if postures is not None else list(POSTURES)
    base = find_resonance(p, "a0", f_min_hz, f_max_hz, step_hz)
    rows = []
    for name in names:
        r = base if name == "a0" else find_resonance(p, name, f_min_hz, f_max_hz, step_hz)
        rows.append(
            PostureRow(
                name,
                get_posture(name).label,
                r.peak,
                r.resonance_hz,
                100.0 * (1.0 - r.peak / base.peak),
            )
        )
    return PostureTable(rows, p)


def curves_table(
    params: ModelParams | None = None,
    postures: Sequence[str] | None = None,
    freqs_hz: ArrayLike | None = None,
) -> pd.DataFrame:
    """STHT magnitude of each posture (columns) against ``frequency_hz``, 1-20 Hz by default."""
    p = params or nominal_parameters()
    f = study_frequencies() if freqs_hz is None else np.asarray(freqs_hz, dtype=np.float64)
    names = list(postures) if postures is not None else list(POSTURES)
    data: dict[str, FloatArray] = {"frequency_hz": f}
    for name in names:
        data[name] = np.abs(stht(p, name, f))
    return pd.DataFrame(data)
