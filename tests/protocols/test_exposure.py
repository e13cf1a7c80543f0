"""The exposure guard against the closed form of a sine's VDV and against the analysis's
weighting of the same record."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from daq.dsp.iso2631 import vdv, weighting_response, wk_weight
from protocols.exposure import ExposureGuard

G = 9.80665
TILT = np.array([0.2, -0.3, 0.93]) / np.linalg.norm([0.2, -0.3, 0.93])


def record(f_hz: float, amp_m_s2: float, still_s: float, vib_s: float, fs_hz: float = 1600.0,
           t0_s: float = 0.0) -> tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.float64]]:
    """A seat record: still, then a sine of ``amp_m_s2`` (m/s²) from rest; axes (3, n) in g of a
    tilted patch, and the vertical acceleration (m/s²)."""
    t = np.arange(int((still_s + vib_s) * fs_hz)) / fs_hz
    vert = np.where(t >= still_s, amp_m_s2 * np.sin(2 * np.pi * f_hz * (t - still_s)), 0.0)
    acc = np.outer(TILT, 1.0 + vert / G).astype(np.float32)
    return ((t0_s + t) * 1e9).astype(np.int64), acc, vert


def feed(g: ExposureGuard, t: NDArray[np.int64], acc: NDArray[np.float32],
         batch: int = 160) -> None:
    for i in range(0, len(t), batch):  # in 100 ms batches at 1.6 kHz, as the runner does
        g.add(t[i:i + batch], acc[0, i:i + batch], acc[1, i:i + batch], acc[2, i:i + batch])


@pytest.mark.parametrize("fs_hz", [400.0, 1600.0])
@pytest.mark.parametrize("f_hz", [1.0, 3.0, 5.0])
def test_guard_vdv_of_a_sine_equals_the_closed_form(f_hz: float, fs_hz: float) -> None:
    amp = (2 * np.pi * f_hz) ** 2 * 0.003
    t, acc, vert = record(f_hz, amp, still_s=2.0, vib_s=40.0, fs_hz=fs_hz)
    g = ExposureGuard()
    feed(g, t, acc, batch=int(fs_hz / 10))
    got = g.reading().vdv_total_m_s175
    # VDV of a sine of peak A over T: A (3T/8)^(1/4), A weighted by |Wk(f)|
    closed = abs(weighting_response(f_hz)[()]) * amp * (3 * 40.0 / 8) ** 0.25
    assert got == pytest.approx(closed, rel=0.01)
    # and the analysis's frequency-domain weighting of the same record, start-up included
    assert got == pytest.approx(vdv(wk_weight(vert, fs_hz), fs_hz), rel=0.002)


def test_trial_share_totals_and_limits() -> None:
    one = abs(weighting_response(5.0)[()]) * 3.0 * (3 * 20.0 / 8) ** 0.25
    g = ExposureGuard(9.1, 21.0)
    for k in range(2):
        g.begin()
        t, acc, _ = record(5.0, 3.0, still_s=2.0, vib_s=20.0, t0_s=100.0 * k)
        feed(g, t, acc)
        r = g.end()
        assert r.vdv_trial_m_s175 == pytest.approx(one, rel=0.01)
    # the minute between the two records has no samples: not counted, not a sampled time
    total = g.reading()
    assert total.vdv_total_m_s175 == pytest.approx(one * 2 ** 0.25, rel=0.01)
    assert total.vdv_trial_m_s175 == r.vdv_trial_m_s175  # ended: the share stops growing
    t, acc, _ = record(5.0, 3.0, still_s=0.0, vib_s=5.0, t0_s=300.0)
    feed(g, t, acc)  # between trials (a motor running down, a rest): still counted
    assert g.reading().vdv_total_m_s175 > total.vdv_total_m_s175
    assert g.reading().vdv_trial_m_s175 == r.vdv_trial_m_s175
    assert total.action == "ok"
    assert ExposureGuard(1.0, 21.0, initial_vdv_m_s175=5.0).reading().action == "warning"
    assert ExposureGuard(1.0, 4.0, initial_vdv_m_s175=5.0).reading().action == "limit"
    carried = ExposureGuard(initial_vdv_m_s175=5.0)
    feed(carried, *record(5.0, 3.0, still_s=2.0, vib_s=20.0)[:2])
    assert carried.reading().vdv_total_m_s175 == pytest.approx((5.0**4 + one**4) ** 0.25,
                                                               rel=0.01)
