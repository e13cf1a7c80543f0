"""Invariants and results of the 4-DOF model (analysis.model)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.signal as sg

from analysis.model import (
    POSTURES,
    ModelParams,
    ModelPosture,
    curve_peak,
    draw_subject,
    find_resonance,
    frequency_response,
    head_transmissibility,
    load_params,
    nominal_parameters,
    parse_assignments,
    posture_table,
    stht,
)

NOMINAL = nominal_parameters()


def _matrix(p: ModelParams, prefix: str, contacts: frozenset[int]) -> np.ndarray:
    """K or C written out from docs/model.md, contacts absent from the posture zeroed."""
    g = {n: getattr(p, prefix + n) for n in ("12", "23", "34", "24", "40")}
    c = [getattr(p, f"{prefix}{i}0") if i in contacts else 0.0 for i in (1, 2, 3)]
    return np.array(
        [
            [g["12"] + c[0], -g["12"], 0, 0],
            [-g["12"], g["12"] + g["23"] + g["24"] + c[1], -g["23"], -g["24"]],
            [0, -g["23"], g["23"] + g["34"] + c[2], -g["34"]],
            [0, -g["24"], -g["34"], g["24"] + g["34"] + g["40"]],
        ]
    )


def _state_space_response(p: ModelParams, posture: str, f_hz: np.ndarray) -> np.ndarray:
    """Independent route: relative coordinates y = z - z0 driven by seat acceleration.

    M y'' + C y' + K y = -M 1 a0 (since K 1 = Bk and C 1 = Bc), as a first-order
    scipy.signal.StateSpace; then H = 1 + s² Y/A.
    """
    contacts = POSTURES[posture].contacts
    M = np.diag([p.m1, p.m2, p.m3, p.m4])
    K, C = _matrix(p, "k", contacts), _matrix(p, "c", contacts)
    Mi = np.linalg.inv(M)
    sys = sg.StateSpace(
        np.block([[np.zeros((4, 4)), np.eye(4)], [-Mi @ K, -Mi @ C]]),
        np.vstack([np.zeros((4, 1)), -np.ones((4, 1))]),
        np.hstack([np.eye(4), np.zeros((4, 4))]),
        np.zeros((4, 1)),
    )
    # scipy's freqresp goes through zeros/poles (SISO only, loses digits); evaluate the
    # realisation C (sI - A)^-1 B directly instead.
    s = 2j * np.pi * f_hz
    eye = np.eye(8)
    g = np.stack([sys.C @ np.linalg.solve(si * eye - sys.A, sys.B) for si in s])[..., 0]
    h: np.ndarray = 1 + (s**2)[:, None] * g
    return h


@pytest.mark.parametrize("posture", list(POSTURES))
def test_unit_gain_at_zero_frequency(posture: str) -> None:
    h = frequency_response(NOMINAL, posture, [0.0, 1e-6])
    np.testing.assert_allclose(np.abs(h), 1.0, atol=1e-9)


@pytest.mark.parametrize("posture", list(POSTURES))
def test_agrees_with_scipy_state_space(posture: str) -> None:
    p = draw_subject(7)
    f = np.linspace(0.5, 30.0, 120)
    ours = frequency_response(p, posture, f)
    ref = _state_space_response(p, posture, f)
    np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=0)


def test_no_contact_posture_equals_a0() -> None:
    f = np.linspace(1, 20, 200)
    empty = ModelPosture("none", frozenset(), "no backrest")
    np.testing.assert_array_equal(stht(NOMINAL, empty, f), stht(NOMINAL, "a0", f))
    # and a7 with its backrest springs and dampers removed is the plain model too
    bare = NOMINAL.replace(k10=0, k20=0, k30=0, c10=0, c20=0, c30=0)
    np.testing.assert_allclose(stht(bare, "a7", f), stht(NOMINAL, "a0", f), rtol=1e-12)


def test_a0_ignores_backrest_parameters() -> None:
    f = np.linspace(1, 20, 50)
    moved = NOMINAL.replace(k10=1.0, c10=9e4, k30=3e5)
    np.testing.assert_array_equal(stht(moved, "a0", f), stht(NOMINAL, "a0", f))


@pytest.mark.parametrize("contact", [1, 2, 3])
def test_small_contact_damping_lowers_a0_peak(contact: int) -> None:
    """A light damper from mass i to the seat (no spring) lowers a0's peak, the more the more."""
    post = ModelPosture(f"damper{contact}", frozenset({contact}), "damper only")
    peaks = [
        find_resonance(NOMINAL.replace(**{f"k{contact}0": 0.0, f"c{contact}0": c}), post).peak
        for c in (0.0, 50.0, 200.0, 500.0)
    ]
    assert peaks[0] == pytest.approx(find_resonance(NOMINAL, "a0").peak, rel=1e-12)
    assert all(b < a for a, b in itertools.pairwise(peaks))


def test_more_buttock_damping_lowers_a0_peak_near_nominal() -> None:
    peaks = [
        find_resonance(NOMINAL.replace(c40=NOMINAL.c40 * f), "a0").peak
        for f in np.linspace(1.0, 1.5, 6)
    ]
    assert all(b < a for a, b in itertools.pairwise(peaks))


def test_heavy_buttock_damping_raises_a0_peak_counterexample() -> None:
    """The issue's 'more damping cannot raise the peak' fails for large buttock damping.

    Pinned so the finding is not lost: at 2x c40 the hips lock to the seat and the second mode
    near 13.7 Hz rises above the nominal first-mode peak.
    """
    nominal = find_resonance(NOMINAL, "a0")
    heavy = find_resonance(NOMINAL.replace(c40=2 * NOMINAL.c40), "a0")
    assert heavy.peak > nominal.peak
    assert heavy.resonance_hz > 10.0


def test_batches_match_single_sets() -> None:
    f = np.linspace(1, 20, 40)
    subjects = [draw_subject(s) for s in range(3)]
    batch = frequency_response(subjects, "a4", f)
    assert batch.shape == (3, 40, 4)
    for i, p in enumerate(subjects):
        np.testing.assert_allclose(batch[i], frequency_response(p, "a4", f), rtol=1e-13)
    grid = stht({"k40": np.array([4e4, 5e4])[:, None], "c40": np.array([2e3, 3e3, 4e3])}, "a0", f)
    assert grid.shape == (2, 3, 40)
    np.testing.assert_allclose(
        grid[1, 2], stht(NOMINAL.replace(k40=5e4, c40=4e3), "a0", f), rtol=1e-13
    )


def test_resonance_refined_beyond_grid() -> None:
    for posture in ("a0", "a3", "a7"):
        r = find_resonance(NOMINAL, posture)
        fine = np.linspace(r.resonance_hz - 0.02, r.resonance_hz + 0.02, 40_001)  # 1e-6 Hz
        mag = np.abs(stht(NOMINAL, posture, fine))
        assert abs(fine[np.argmax(mag)] - r.resonance_hz) < 1e-3
        assert r.peak == pytest.approx(mag.max(), rel=1e-9)


def test_curve_peak_of_sampled_parabola() -> None:
    f = np.arange(1.0, 5.0, 0.1)
    r = curve_peak(f, 2.0 - (f - 2.537) ** 2)
    assert r.resonance_hz == pytest.approx(2.537, abs=1e-9)
    assert r.peak == pytest.approx(2.0, abs=1e-9)


def test_posture_table_reduction_and_order() -> None:
    table = posture_table()
    df = table.to_pandas()
    assert list(df["posture"]) == list(POSTURES)
    a0 = df.iloc[0]
    assert a0["reduction_pct"] == 0.0
    expected = 100 * (1 - df["peak"] / a0["peak"])
    np.testing.assert_allclose(df["reduction_pct"], expected, rtol=1e-12)
    # a head contact takes out a large part of the resonance
    assert table.rows[1].posture == "a1"
    assert table.rows[1].reduction_pct > 10


def test_head_transmissibility_keeps_shape() -> None:
    fn = head_transmissibility(NOMINAL)
    f = np.linspace(1, 20, 12).reshape(3, 4)
    out = fn("a2", f)
    assert out.shape == (3, 4)
    np.testing.assert_allclose(out.ravel(), stht(NOMINAL, "a2", f.ravel()), rtol=1e-14)


def test_draw_subject_reproducible_and_plausible() -> None:
    assert draw_subject(3) == draw_subject(3)
    assert draw_subject(3) != draw_subject(4)
    subjects = [draw_subject(s) for s in range(300)]
    scale = np.array([s.m4 / NOMINAL.m4 for s in subjects])
    body = 78.8 * scale
    assert body.min() >= 56.5
    assert body.max() <= 95.0
    assert abs(body.mean() - 78.8) < 2.0
    for s, sc in zip(subjects[:20], scale[:20], strict=True):
        assert s.m1 / NOMINAL.m1 == pytest.approx(sc)
        assert s.k10 == s.k40
        assert s.c30 == s.c40
    spread = np.std(np.log([s.c12 / NOMINAL.c12 for s in subjects]))
    assert 0.10 < spread < 0.20


def test_params_overrides(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="unknown"):
        NOMINAL.replace(k99=1.0)
    with pytest.raises(ValueError, match="positive"):
        ModelParams(m1=0.0)
    assert parse_assignments(["k12=130000", "c40=2000.5"]) == {"k12": 130000.0, "c40": 2000.5}
    with pytest.raises(ValueError, match="NAME=VALUE"):
        parse_assignments(["k12"])
    path = tmp_path / "p.toml"
    path.write_text("[model]\nk12 = 120000\nm1 = 5\n")
    p = load_params(path)
    assert (p.k12, p.m1, p.k40) == (120000.0, 5.0, NOMINAL.k40)
    assert p.as_dict()["k12"] == "120000"
    path.write_text("k12 = 'soft'\n")
    with pytest.raises(ValueError, match="must be a number"):
        load_params(path)
