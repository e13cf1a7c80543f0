"""Backrest design studies on the model: the (K, C) contact sweep and the optimum backrest.

All four seat contacts share one stiffness K (N/m) and one damping C (N·s/m); the box is the
nominal buttock values scaled down and up by a third (``docs/model.md`` questions 2-4).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from analysis.model.params import ModelParams, ModelPosture, get_posture, nominal_parameters
from analysis.model.response import (
    ComplexArray,
    FloatArray,
    assemble,
    laplace,
    param_arrays,
    refine_peaks,
    stht,
    study_frequencies,
)

#: The design box of ``docs/model.md``: contact stiffness, N/m, and damping, N·s/m.
K_RANGE_N_PER_M = (37_000.0, 66_000.0)
C_RANGE_NS_PER_M = (1_900.0, 3_300.0)

#: Resolution the optimum is refined to: stiffness, N/m, and damping, N·s/m.
K_TOL_N_PER_M = 10.0
C_TOL_NS_PER_M = 1.0

Objective = Literal["peak", "area"]

_CONTACTS = ("10", "20", "30", "40")
# Grid cells per block of the fast sweep: bounds temporaries to ~100 MB whatever the grid.
_BLOCK = 2_000_000
# Above this eigenvector condition number the modal shortcut is not trusted.
_MAX_COND = 1e8


def contact_batch(
    params: ModelParams, stiffness_n_per_m: ArrayLike, damping_ns_per_m: ArrayLike
) -> dict[str, FloatArray]:
    """Batch-shaped parameter arrays where all four contacts take the given K and C values."""
    k, c = np.broadcast_arrays(
        np.asarray(stiffness_n_per_m, dtype=np.float64),
        np.asarray(damping_ns_per_m, dtype=np.float64),
    )
    p = {n: np.broadcast_to(a, k.shape) for n, a in param_arrays(params).items()}
    for i in _CONTACTS:
        p[f"k{i}"], p[f"c{i}"] = k, c
    return p


def _full_contact_head(
    params: ModelParams, k: FloatArray, c: FloatArray, f: FloatArray
) -> ComplexArray | None:
    """Head response of a7 on the grid ``k × c × f`` (shape ``(nk, nc, nf)``), or None.

    In full contact every mass meets the seat through the same impedance ``σ = K + sC``, so
    ``A(s) = A_int(s) + σ I`` and ``Bk + s Bc = σ 1``. With ``A_int = V Λ V⁻¹`` (one 4×4 eigen
    decomposition per frequency, shared by the whole grid) the head row is
    ``σ Σ_r V[0, r] (V⁻¹ 1)_r / (λ_r + σ)``: four divisions per grid point instead of a solve.
    Returns None when the eigenvectors are too ill-conditioned to trust.
    """
    p = param_arrays(params)
    for i in _CONTACTS:
        p[f"k{i}"] = p[f"c{i}"] = np.zeros(())
    s = laplace(f)
    A_int, _ = assemble(p, (1.0, 1.0, 1.0), s)
    lam, V = np.linalg.eig(A_int)
    if float(np.max(np.linalg.cond(V))) > _MAX_COND:
        return None
    w = np.linalg.solve(V, np.ones((f.size, 4, 1), dtype=np.complex128))[..., 0]
    g = V[:, 0, :] * w
    out = np.empty((k.size, c.size, f.size), dtype=np.complex128)
    rows = max(1, _BLOCK // max(1, c.size * f.size))
    for start in range(0, k.size, rows):
        sigma = k[start : start + rows, None, None] + s * c[None, :, None]
        acc = np.zeros_like(sigma)
        for r in range(4):
            acc += g[:, r] / (lam[:, r] + sigma)
        out[start : start + rows] = sigma * acc
    return out


def contact_head_response(
    params: ModelParams | None,
    posture: str | ModelPosture,
    stiffness_n_per_m: ArrayLike,
    damping_ns_per_m: ArrayLike,
    freqs_hz: ArrayLike,
) -> ComplexArray:
    """Complex STHT on the grid K (N/m) × C (N·s/m) × f (Hz): shape ``(nk, nc, nf)``."""
    base = params or nominal_parameters()
    post = get_posture(posture)
    k = np.atleast_1d(np.asarray(stiffness_n_per_m, dtype=np.float64))
    c = np.atleast_1d(np.asarray(damping_ns_per_m, dtype=np.float64))
    f = np.asarray(freqs_hz, dtype=np.float64)
    if post.contacts == frozenset({1, 2, 3}):
        fast = _full_contact_head(base, k, c, f)
        if fast is not None:
            return fast
    batch = contact_batch(base, k[:, None], c[None, :])
    return stht(batch, post, f)


@dataclass(frozen=True)
class SweepResult:
    """Peak STHT, resonance (Hz) and area under STHT (Hz) over the (K, C) grid.

    Surfaces have shape ``(len(stiffness_n_per_m), len(damping_ns_per_m))``.
    """

    posture: str
    stiffness_n_per_m: FloatArray
    damping_ns_per_m: FloatArray
    peak: FloatArray
    resonance_hz: FloatArray
    area: FloatArray

    def to_pandas(self) -> pd.DataFrame:
        """Long table: stiffness_n_per_m, damping_ns_per_m, peak, resonance_hz, area."""
        kk, cc = np.meshgrid(self.stiffness_n_per_m, self.damping_ns_per_m, indexing="ij")
        return pd.DataFrame(
            {
                "stiffness_n_per_m": kk.ravel(),
                "damping_ns_per_m": cc.ravel(),
                "peak": self.peak.ravel(),
                "resonance_hz": self.resonance_hz.ravel(),
                "area": self.area.ravel(),
            }
        )


def sweep(
    params: ModelParams | None = None,
    *,
    posture: str = "a7",
    n_k: int = 60,
    n_c: int = 60,
    k_range_n_per_m: tuple[float, float] = K_RANGE_N_PER_M,
    c_range_ns_per_m: tuple[float, float] = C_RANGE_NS_PER_M,
    freqs_hz: ArrayLike | None = None,
) -> SweepResult:
    """Sweep the shared contact stiffness (N/m) and damping (N·s/m) over an ``n_k × n_c`` grid.

    For every grid point: the refined peak STHT and resonance (Hz) over ``freqs_hz`` (default
    1-20 Hz in 0.01 Hz steps) and the area under the STHT curve (trapezoid, Hz).
    """
    if n_k < 2 or n_c < 2:
        raise ValueError("the sweep needs at least 2 points on each axis")
    base = params or nominal_parameters()
    k = np.linspace(*k_range_n_per_m, n_k)
    c = np.linspace(*c_range_ns_per_m, n_c)
    f = study_frequencies() if freqs_hz is None else np.asarray(freqs_hz, dtype=np.float64)
    mag = np.abs(contact_head_response(base, posture, k, c, f))
    peak, res = refine_peaks(
        contact_batch(base, k[:, None], c[None, :]), get_posture(posture), f, mag
    )
    area = np.trapezoid(mag, f, axis=-1)
    return SweepResult(posture, k, c, peak, res, area)


@dataclass(frozen=True)
class DesignResult:
    """The optimum backrest: contact stiffness (N/m), damping (N·s/m) and its performance."""

    objective: str
    stiffness_n_per_m: float
    damping_ns_per_m: float
    peak: float
    resonance_hz: float
    area: float
    on_boundary: bool
    evaluations: int

    def to_dict(self) -> dict[str, str | float | bool]:
        """The JSON record of ``analyze model optimize``."""
        return {
            "objective": self.objective,
            "stiffness_n_per_m": self.stiffness_n_per_m,
            "damping_ns_per_m": self.damping_ns_per_m,
            "peak": self.peak,
            "resonance_hz": self.resonance_hz,
            "area": self.area,
            "on_boundary": self.on_boundary,
        }


def _evaluate(
    base: ModelParams, post: ModelPosture, k: FloatArray, c: FloatArray, f: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Peak, resonance (Hz) and area for paired points ``(k[i], c[i])``."""
    batch = contact_batch(base, k, c)
    mag = np.abs(stht(batch, post, f))
    peak, res = refine_peaks(batch, post, f, mag)
    return peak, res, np.trapezoid(mag, f, axis=-1)


def optimize(
    objective: Objective,
    params: ModelParams | None = None,
    *,
    posture: str = "a7",
    k_range_n_per_m: tuple[float, float] = K_RANGE_N_PER_M,
    c_range_ns_per_m: tuple[float, float] = C_RANGE_NS_PER_M,
    freqs_hz: ArrayLike | None = None,
) -> DesignResult:
    """Choose the contact (K, C) in the box minimising the peak STHT or the area under STHT.

    ``objective`` is ``"peak"`` (periodic excitation: min over K, C of max over f) or
    ``"area"`` (non-periodic: min of the integral of STHT over f). A 25 × 25 grid picks the
    start; a compass search (the 8 neighbours evaluated as one batch, steps halved on failure)
    refines it until the steps are below 10 N/m and 1 N·s/m. ``on_boundary`` says the optimum
    lies within those tolerances of an edge of the box.
    """
    if objective not in ("peak", "area"):
        raise ValueError(f"objective must be 'peak' or 'area', got {objective!r}")
    base = params or nominal_parameters()
    post = get_posture(posture)
    f = study_frequencies() if freqs_hz is None else np.asarray(freqs_hz, dtype=np.float64)
    (k_lo, k_hi), (c_lo, c_hi) = k_range_n_per_m, c_range_ns_per_m
    coarse = sweep(
        base, posture=post.name, n_k=25, n_c=25,
        k_range_n_per_m=k_range_n_per_m, c_range_ns_per_m=c_range_ns_per_m, freqs_hz=f,
    )  # fmt: skip
    surface = coarse.peak if objective == "peak" else coarse.area
    ik, ic = np.unravel_index(int(np.argmin(surface)), surface.shape)
    k0, c0 = float(coarse.stiffness_n_per_m[ik]), float(coarse.damping_ns_per_m[ic])
    step_k = float(coarse.stiffness_n_per_m[1] - coarse.stiffness_n_per_m[0])
    step_c = float(coarse.damping_ns_per_m[1] - coarse.damping_ns_per_m[0])
    pick = 0 if objective == "peak" else 2
    best = _evaluate(base, post, np.array([k0]), np.array([c0]), f)
    value = float(best[pick][0])
    evaluations = surface.size + 1
    dirs = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1) if (a, b) != (0, 0)], float)
    while step_k >= K_TOL_N_PER_M / 2 or step_c >= C_TOL_NS_PER_M / 2:
        kc = np.clip(k0 + dirs[:, 0] * step_k, k_lo, k_hi)
        cc = np.clip(c0 + dirs[:, 1] * step_c, c_lo, c_hi)
        trial = _evaluate(base, post, kc, cc, f)
        evaluations += kc.size
        j = int(np.argmin(trial[pick]))
        if float(trial[pick][j]) < value:
            k0, c0, value = float(kc[j]), float(cc[j]), float(trial[pick][j])
            best = tuple(t[j : j + 1] for t in trial)  # type: ignore[assignment]
        else:
            step_k, step_c = step_k / 2, step_c / 2
    on_boundary = bool(
        min(k0 - k_lo, k_hi - k0) <= K_TOL_N_PER_M or min(c0 - c_lo, c_hi - c0) <= C_TOL_NS_PER_M
    )
    return DesignResult(
        objective, k0, c0, float(best[0][0]), float(best[1][0]), float(best[2][0]),
        on_boundary, evaluations,
    )  # fmt: skip
