"""The (K, C) sweep and the backrest optimum."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.model import (
    C_RANGE_NS_PER_M,
    K_RANGE_N_PER_M,
    contact_head_response,
    find_resonance,
    nominal_parameters,
    optimize,
    stht,
    study_frequencies,
    sweep,
)
from analysis.model.design import contact_batch

NOMINAL = nominal_parameters()


def test_modal_shortcut_matches_direct_solve() -> None:
    k = np.linspace(*K_RANGE_N_PER_M, 5)
    c = np.linspace(*C_RANGE_NS_PER_M, 4)
    f = study_frequencies(1, 20, 0.05)
    fast = contact_head_response(NOMINAL, "a7", k, c, f)
    direct = stht(contact_batch(NOMINAL, k[:, None], c[None, :]), "a7", f)
    assert fast.shape == (5, 4, f.size)
    np.testing.assert_allclose(fast, direct, rtol=1e-11)


def test_sweep_surfaces_match_pointwise_results() -> None:
    result = sweep(n_k=4, n_c=3)
    assert result.peak.shape == (4, 3)
    df = result.to_pandas()
    assert len(df) == 12
    row = df.iloc[7]
    p = NOMINAL.with_contacts(row["stiffness_n_per_m"], row["damping_ns_per_m"])
    r = find_resonance(p, "a7")
    assert row["peak"] == pytest.approx(r.peak, rel=1e-12)
    assert row["resonance_hz"] == pytest.approx(r.resonance_hz, abs=1e-6)
    f = study_frequencies()
    assert row["area"] == pytest.approx(np.trapezoid(np.abs(stht(p, "a7", f)), f), rel=1e-10)


@pytest.mark.parametrize("objective", ["peak", "area"])
def test_optimum_beats_grid_and_neighbours(objective: str) -> None:
    opt = optimize(objective)  # type: ignore[arg-type]
    (k_lo, k_hi), (c_lo, c_hi) = K_RANGE_N_PER_M, C_RANGE_NS_PER_M
    assert k_lo <= opt.stiffness_n_per_m <= k_hi
    assert c_lo <= opt.damping_ns_per_m <= c_hi
    value = opt.peak if objective == "peak" else opt.area
    grid = sweep(n_k=30, n_c=30)
    surface = grid.peak if objective == "peak" else grid.area
    assert value <= surface.min() + 1e-12
    # no neighbour at the refinement tolerance (10 N/m, 1 N·s/m) inside the box does better
    for dk, dc in [(10, 0), (-10, 0), (0, 1), (0, -1)]:
        k = float(np.clip(opt.stiffness_n_per_m + dk, k_lo, k_hi))
        c = float(np.clip(opt.damping_ns_per_m + dc, c_lo, c_hi))
        p = NOMINAL.with_contacts(k, c)
        f = study_frequencies()
        other = (
            find_resonance(p, "a7").peak
            if objective == "peak"
            else float(np.trapezoid(np.abs(stht(p, "a7", f)), f))
        )
        assert other >= value - 1e-12
    on_edge = (
        min(opt.stiffness_n_per_m - k_lo, k_hi - opt.stiffness_n_per_m) <= 10
        or min(opt.damping_ns_per_m - c_lo, c_hi - opt.damping_ns_per_m) <= 1
    )
    assert opt.on_boundary == on_edge


def test_optimum_follows_a_narrower_box() -> None:
    # Peak STHT falls with damping, so in a narrow damping band the optimum sits on its top.
    opt = optimize("peak", k_range_n_per_m=(37_000, 66_000), c_range_ns_per_m=(2_000, 2_200))
    assert opt.on_boundary
    assert opt.damping_ns_per_m == pytest.approx(2_200, abs=1)
