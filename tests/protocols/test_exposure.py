"""The exposure guard against the closed form of a sine's VDV."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from protocols.exposure import ExposureGuard


def sine_hold(f_hz: float, amp_m_s2: float, dur_s: float, fs_hz: float = 1600.0,
              t0_s: float = 0.0) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
    t = t0_s + np.arange(int(dur_s * fs_hz)) / fs_hz
    az_g = 1.0 + amp_m_s2 / 9.80665 * np.sin(2 * np.pi * f_hz * t)
    return (t * 1e9).astype(np.int64), az_g.astype(np.float32)


def test_vdv_of_sine_holds_adds_by_fourth_powers() -> None:
    # VDV of a sine of peak A over T: A (3T/8)^(1/4); |Wk| at 5 Hz is 1.039 (ISO 2631-1 table)
    want_one = 1.039 * 3.0 * (3 * 40.0 / 8) ** 0.25
    g = ExposureGuard(9.1, 21.0)
    for k in range(2):
        g.begin()
        t, az = sine_hold(5.0, 3.0, 40.0, t0_s=100.0 * k)
        zero = np.zeros_like(az)
        for i in range(0, len(t), 160):  # fed in 100 ms batches, as the runner does
            sl = slice(i, i + 160)
            g.add(t[sl], zero[sl] + np.float32(0.02), zero[sl], az[sl])
        r = g.end()
        assert abs(r.vdv_trial_m_s175 / want_one - 1) < 0.03
    total = g.reading()
    assert abs(total.vdv_total_m_s175 / (want_one * 2 ** 0.25) - 1) < 0.03
    assert total.action == "ok"
    assert ExposureGuard(1.0, 21.0, initial_vdv_m_s175=5.0).reading().action == "warning"
    assert ExposureGuard(1.0, 4.0, initial_vdv_m_s175=5.0).reading().action == "limit"
