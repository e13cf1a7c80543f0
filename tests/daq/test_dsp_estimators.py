"""Transmissibility estimators on synthetic trials with a known transfer."""

from __future__ import annotations

import numpy as np
import pytest

from daq.dsp.estimators import (
    h1,
    harmonic_residual,
    lockin_ratio,
    peak_ratio,
    periodic_hann,
    rms_ratio,
)

FS = 1600.0


def _trial(h: complex, f_hz: float, noise: float, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    t = np.arange(int(30 * FS)) / FS
    amp = (2 * np.pi * f_hz) ** 2 * 0.003  # 3 mm displacement drive, m/s²
    seat = amp * np.cos(2 * np.pi * f_hz * t)
    head = abs(h) * amp * np.cos(2 * np.pi * f_hz * t + np.angle(h))
    return t, seat + noise * rng.normal(size=t.size), head + noise * rng.normal(size=t.size)


@pytest.mark.parametrize("f_hz", [1.0, 3.0, 5.0])
def test_lockin_and_h1_recover_the_transfer(f_hz: float) -> None:
    h_true = 1.8 * np.exp(-0.7j)
    t, seat, head = _trial(h_true, f_hz, noise=0.02)
    z = lockin_ratio(head, t, seat, t, f_hz)
    assert abs(z) == pytest.approx(abs(h_true), rel=5e-3)
    assert np.angle(z) == pytest.approx(np.angle(h_true), abs=5e-3)
    est = h1(seat, head, FS, f_hz)
    assert abs(est.h) == pytest.approx(abs(h_true), rel=1e-2)
    assert est.coherence > 0.9


def test_peak_ratio_is_biased_by_noise_where_lockin_is_not() -> None:
    # At 1 Hz the drive is only ~0.12 m/s²: MEMS noise (~0.02 m/s²) inflates the seat maximum.
    t, seat, head = _trial(2.0 + 0j, 1.0, noise=0.03, seed=4)
    pr = peak_ratio(head, seat)
    li = abs(lockin_ratio(head, t, seat, t, 1.0))
    assert abs(li / 2.0 - 1) < 0.01
    assert pr / 2.0 - 1 < -0.01  # toward 1
    assert rms_ratio(head, seat) == pytest.approx(2.0, rel=0.05)


def test_h1_coherence_drops_with_uncorrelated_head() -> None:
    rng = np.random.default_rng(5)
    t, seat, _ = _trial(1.0 + 0j, 2.0, noise=0.01)
    head = rng.normal(size=t.size)
    assert h1(seat, head, FS, 2.0).coherence < 0.5


def test_harmonic_residual_removes_drive_and_harmonics() -> None:
    t = np.arange(int(10 * FS)) / FS
    x = np.sin(2 * np.pi * 2 * t) + 0.3 * np.cos(2 * np.pi * 4 * t) + 2.0
    assert np.max(np.abs(harmonic_residual(x, t, 2.0))) < 1e-9
    two = harmonic_residual(np.stack([x, 2 * x + np.sin(2 * np.pi * 6 * t)]), t, 2.0)
    assert two.shape == (2, t.size)  # several signals share one fit's design
    assert np.max(np.abs(two)) < 1e-9


@pytest.mark.parametrize(("f_hz", "window_s"), [(1.0, 7.0), (1.5, 5.0), (1.0, 3.2)])
def test_h1_in_a_short_window_keeps_whole_cycles_and_the_drive_bin(f_hz: float,
                                                                   window_s: float) -> None:
    """Too short for 3 segments of 2 s: the segments still hold whole drive cycles, so the bin
    sits on the drive (a 1 Hz, 7 s window once put it at 0.857 Hz)."""
    h_true = 1.3 * np.exp(-0.4j)
    _, seat, head = _trial(h_true, f_hz, noise=0.02, seed=2)
    n = int(window_s * FS)
    est = h1(seat[:n], head[:n], FS, f_hz)
    assert est.f_bin_hz == pytest.approx(f_hz, rel=1e-4)
    assert abs(est.h) == pytest.approx(abs(h_true), rel=1e-2)
    assert np.angle(est.h) == pytest.approx(np.angle(h_true), abs=1e-2)


def test_periodic_hann_is_scipys_to_the_bit() -> None:
    """h1's window without scipy.signal: the same bits as scipy's, so no number moves."""
    from scipy import signal

    for n in (2, 3, 64, 1000, 1601, 4096, 12345):
        assert np.array_equal(periodic_hann(n), signal.get_window("hann", n))
