"""Benchmark: the a7 (K, C) sweep, 60 x 60 grid x 1901 frequencies, vs python-control.

Baseline: ``control.frequency_response`` of the same model (8-state realisation, seat
displacement -> head) at the same points, in the same run. The full baseline grid would take
minutes, so a spread subset of grid points is timed and extrapolated per point.
"""

from __future__ import annotations

import statistics
import time

import control
import numpy as np

from analysis.model import ModelParams, nominal_parameters, stht, study_frequencies, sweep

N_K = N_C = 60
N_BASELINE_POINTS = 24
REPEATS = 3
FLOOR = 20.0
GOAL = 50.0


def _control_system(p: ModelParams) -> control.StateSpace:
    """Seat displacement -> head displacement, states (z, M z' - Bc z0) to absorb the z0' term."""
    M = np.diag([p.m1, p.m2, p.m3, p.m4])
    Mi = np.linalg.inv(M)

    def mat(x: str) -> np.ndarray:
        g = {n: getattr(p, x + n) for n in ("12", "23", "34", "24", "10", "20", "30", "40")}
        return np.array(
            [
                [g["12"] + g["10"], -g["12"], 0, 0],
                [-g["12"], g["12"] + g["23"] + g["24"] + g["20"], -g["23"], -g["24"]],
                [0, -g["23"], g["23"] + g["34"] + g["30"], -g["34"]],
                [0, -g["24"], -g["34"], g["24"] + g["34"] + g["40"]],
            ]
        )

    K, C = mat("k"), mat("c")
    bk = np.array([[p.k10], [p.k20], [p.k30], [p.k40]])
    bc = np.array([[p.c10], [p.c20], [p.c30], [p.c40]])
    A = np.block([[np.zeros((4, 4)), Mi], [-K, -C @ Mi]])
    B = np.vstack([Mi @ bc, bk - C @ Mi @ bc])
    out = np.zeros((1, 8))
    out[0, 0] = 1.0
    return control.ss(A, B, out, np.zeros((1, 1)))


def test_bench_sweep_vs_python_control() -> None:
    base = nominal_parameters()
    f = study_frequencies()
    assert f.size == 1901
    omega = 2 * np.pi * f

    ours = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        result = sweep(base, n_k=N_K, n_c=N_C)
        ours.append(time.perf_counter() - t0)
    ours_s = statistics.median(ours)

    rng = np.random.default_rng(0)
    picks = rng.choice(N_K * N_C, N_BASELINE_POINTS, replace=False)
    per_point = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        for idx in picks:
            i, j = divmod(int(idx), N_C)
            p = base.with_contacts(result.stiffness_n_per_m[i], result.damping_ns_per_m[j])
            resp = control.frequency_response(_control_system(p), omega)
            mag = np.asarray(resp.magnitude).reshape(-1)
            peak_on_grid = float(mag.max())
        per_point.append((time.perf_counter() - t0) / N_BASELINE_POINTS)
    baseline_s = statistics.median(per_point) * N_K * N_C

    # Same model on both sides: last baseline point agrees with ours on the grid.
    want = np.abs(stht(p, "a7", f)).max()
    assert abs(peak_on_grid - want) < 1e-9 * want
    assert result.peak[i, j] >= peak_on_grid - 1e-12

    ratio = baseline_s / ours_s
    print(
        f"\nmodel sweep a7 {N_K}x{N_C} grid x {f.size} freqs: ours {ours_s:.3f} s "
        f"(median of {REPEATS}; includes peak refinement and area); python-control "
        f"{baseline_s:.1f} s extrapolated from {N_BASELINE_POINTS} points "
        f"({baseline_s / (N_K * N_C) * 1e3:.2f} ms/point, median of {REPEATS}); "
        f"speed-up {ratio:.0f}x (floor {FLOOR:.0f}x, goal {GOAL:.0f}x)"
    )
    assert ratio >= FLOOR
