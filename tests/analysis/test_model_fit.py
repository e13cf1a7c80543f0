"""Fitting model parameters to an STHT curve."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.model import draw_subject, fit, nominal_parameters, stht

F = np.arange(1.0, 20.0001, 0.25)


@pytest.mark.parametrize("use_phase", [True, False])
def test_fit_recovers_known_parameters(use_phase: bool) -> None:
    truth = nominal_parameters().replace(k40=38_000.0, c40=1_900.0, k24=150_000.0)
    h = stht(truth, "a0", F)
    result = fit(F, np.abs(h), np.angle(h) if use_phase else None, ["k40", "c40", "k24"])
    assert result.success
    for name in ("k40", "c40", "k24"):
        assert result.value(name) == pytest.approx(getattr(truth, name), rel=1e-6)
    assert result.residual_rms < 1e-8
    assert result.params.k40 == pytest.approx(38_000.0, rel=1e-6)


def test_fit_with_noise_reports_honest_uncertainty() -> None:
    truth = draw_subject(11)
    h = stht(truth, "a1", F)
    rng = np.random.default_rng(5)
    noisy = np.abs(h) * (1 + 0.01 * rng.standard_normal(F.size))
    result = fit(F, noisy, None, ["k40", "c40"], posture="a1", initial=truth.replace(k40=6e4))
    df = result.to_pandas()
    assert list(df.columns) == ["name", "value", "stderr", "initial", "lower", "upper"]
    for name in ("k40", "c40"):
        i = result.names.index(name)
        assert result.stderr[i] > 0
        assert abs(result.values[i] - getattr(truth, name)) < 4 * result.stderr[i]
    assert 0.005 < result.residual_rms < 0.02
    assert result.r_squared > 0.9


def test_fit_respects_bounds_and_rejects_bad_input() -> None:
    h = stht(nominal_parameters(), "a0", F)
    result = fit(F, np.abs(h), None, ["k40"], bounds={"k40": (60_000.0, 80_000.0)})
    assert result.value("k40") == pytest.approx(60_000.0, rel=1e-6)
    with pytest.raises(ValueError, match="unknown"):
        fit(F, np.abs(h), None, ["kXX"])
    with pytest.raises(ValueError, match="same"):
        fit(F, np.abs(h)[:-1])
