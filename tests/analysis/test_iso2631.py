"""ISO 2631-1 weighting against the standard's check values, and the exposure metrics."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.iso2631 import (
    crest_factor,
    mtvv,
    running_rms,
    vdv,
    vdv_total,
    weighted_rms,
    wk_magnitude,
    wk_weight,
)
from analysis.signals import lockin

# ISO 2631-1 table values of |Wk| at nominal band centres (measurement.md).
CHECK = [(0.5, 0.418), (1.0, 0.482), (2.0, 0.531), (4.0, 0.967), (5.0, 1.039),
         (6.3, 1.054), (8.0, 1.036)]
FS = 1600.0


@pytest.mark.parametrize(("f_hz", "expected"), CHECK)
def test_wk_magnitude_check_values(f_hz: float, expected: float) -> None:
    assert wk_magnitude(f_hz) == pytest.approx(expected, rel=0.005)


@pytest.mark.parametrize("method", ["fft", "iir"])
@pytest.mark.parametrize(("f_hz", "expected"), CHECK)
def test_wk_weight_applied_to_sines(f_hz: float, expected: float, method: str) -> None:
    t = np.arange(int(40 * FS)) / FS
    aw = wk_weight(np.sin(2 * np.pi * f_hz * t), FS, method=method)
    mid = slice(t.size // 4, 3 * t.size // 4)  # past the filter's start-up transient
    amp, _ = lockin(aw[mid], t[mid], f_hz)
    assert amp == pytest.approx(expected, rel=0.005)


def test_pure_sine_crest_factor_and_rms() -> None:
    t = np.arange(int(10 * FS)) / FS
    x = 3.0 * np.sin(2 * np.pi * 2.0 * t)
    assert crest_factor(x) == pytest.approx(np.sqrt(2), rel=1e-4)
    assert weighted_rms(x) == pytest.approx(3.0 / np.sqrt(2), rel=1e-4)


def test_vdv_of_sine_and_total() -> None:
    # ∫ (A sin)^4 dt over T = 3/8 A^4 T.
    t = np.arange(int(20 * FS)) / FS
    x = 2.0 * np.sin(2 * np.pi * 4.0 * t)
    assert vdv(x, FS) == pytest.approx((3 / 8 * 16 * 20) ** 0.25, rel=1e-4)
    assert vdv_total([vdv(x, FS)] * 16) == pytest.approx(2 * vdv(x, FS), rel=1e-9)


def test_running_rms_catches_a_burst() -> None:
    x = np.zeros(int(10 * FS))
    x[int(5 * FS):int(6 * FS)] = 2.0
    assert mtvv(x, FS) == pytest.approx(2.0, rel=1e-9)
    assert running_rms(x, FS).min() == 0.0
