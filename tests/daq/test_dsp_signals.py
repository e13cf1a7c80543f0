"""Signal primitives: gravity projection, drive frequency, lock-in."""

from __future__ import annotations

import numpy as np
import pytest

from daq.dsp.signals import G_M_S2, drive_frequency, lockin, vertical_acceleration, whole_cycles

FS = 1600.0


def test_vertical_acceleration_is_independent_of_mounting() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(int(20 * FS)) / FS
    vert_g = 1.0 + 0.2 * np.sin(2 * np.pi * 3.0 * t)
    # A random rotation: the patch stuck on at any angle.
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    acc = q @ np.stack([np.zeros_like(t), np.zeros_like(t), vert_g])
    a, unit = vertical_acceleration(*acc)
    assert np.allclose(np.abs(unit), np.abs(q[:, 2]), atol=1e-6)
    amp, _ = lockin(a, t, 3.0)
    assert amp == pytest.approx(0.2 * G_M_S2, rel=1e-6)
    assert abs(a.mean()) < 1e-9


@pytest.mark.parametrize("f_hz", [1.0, 2.37, 4.5, 5.0])
def test_drive_frequency_beyond_the_bin(f_hz: float) -> None:
    rng = np.random.default_rng(2)
    n = int(30 * FS)
    t = np.arange(n) / FS
    x = np.sin(2 * np.pi * f_hz * t + 0.3) + 0.2 * np.sin(6 * np.pi * f_hz * t)
    x += 0.05 * rng.normal(size=n)
    bin_hz = FS / n
    assert abs(drive_frequency(x, FS) - f_hz) < bin_hz / 50


def test_lockin_amplitude_phase_under_noise_and_harmonics() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(int(30 * FS)) / FS
    x = 0.7 * np.cos(2 * np.pi * 2.0 * t - 1.1) + 0.3 * np.cos(4 * np.pi * 2.0 * t) + 5.0
    x += 0.1 * rng.normal(size=t.size)
    amp, ph = lockin(x, t, 2.0)
    assert amp == pytest.approx(0.7, rel=2e-3)
    assert ph == pytest.approx(-1.1, abs=3e-3)


def test_whole_cycles() -> None:
    n = whole_cycles(10_000, FS, 3.0)
    cycles = n * 3.0 / FS
    assert abs(cycles - round(cycles)) < 3.0 / FS
    assert n <= 10_000
