"""ISO 2631-1 weighting against the standard's check values, and the exposure metrics of pure
sines against their closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from daq.dsp import iso2631
from daq.dsp.iso2631 import (
    SETTLE_S,
    WeightingFilter,
    crest_factor,
    mtvv,
    running_rms,
    steady_weight,
    vdv,
    vdv_total,
    weighted_rms,
    weighting_response,
    weighting_sos,
    wk_magnitude,
    wk_weight,
)
from daq.dsp.signals import lockin

# ISO 2631-1 table values of |Wk| at nominal band centres (docs/measurement.md).
CHECK = [(0.5, 0.418), (1.0, 0.482), (2.0, 0.531), (4.0, 0.967), (5.0, 1.039),
         (6.3, 1.054), (8.0, 1.036)]
FS = 1600.0
PROTOCOL_HZ = [1.0 + 0.5 * i for i in range(9)]


@pytest.mark.parametrize(("f_hz", "expected"), CHECK)
def test_wk_magnitude_check_values(f_hz: float, expected: float) -> None:
    assert wk_magnitude(f_hz) == pytest.approx(expected, rel=0.005)


@pytest.mark.parametrize("route", ["fft", "filter in chunks"])
@pytest.mark.parametrize(("f_hz", "expected"), CHECK)
def test_weighting_applied_to_sines(f_hz: float, expected: float, route: str) -> None:
    t = np.arange(int(40 * FS)) / FS
    x = np.sin(2 * np.pi * f_hz * t)
    if route == "fft":
        aw = wk_weight(x, FS)
    else:
        filt = WeightingFilter(FS)
        aw = np.concatenate([filt(x[i:i + 160]) for i in range(0, x.size, 160)])
    mid = slice(t.size // 4, 3 * t.size // 4)  # past the filter's start-up transient
    amp, _ = lockin(aw[mid], t[mid], f_hz)
    assert amp == pytest.approx(expected, rel=0.005)


@pytest.mark.parametrize("weighting", ["k", "d"])
@pytest.mark.parametrize("fs_hz", [200.0, 400.0, 1600.0])
@pytest.mark.parametrize("prewarp_hz", [1.0, 3.3, 5.0])
def test_digital_filter_equals_analogue_at_the_prewarp_frequency(
        weighting: str, fs_hz: float, prewarp_hz: float) -> None:
    sos = weighting_sos(fs_hz, weighting, prewarp_hz)
    _, h = signal.sosfreqz(sos, worN=[prewarp_hz], fs=fs_hz)
    assert abs(h[0] / weighting_response(prewarp_hz, weighting)[()] - 1) < 1e-9


def test_digital_filter_close_to_analogue_in_the_band() -> None:
    # the bounds weighting_sos's docstring states, at 1.6 kHz prewarped at 5 Hz
    f = np.linspace(0.5, 20.0, 400)
    _, h = signal.sosfreqz(weighting_sos(FS), worN=f, fs=FS)
    err = np.abs(h / weighting_response(f) - 1)
    assert err[f <= 5.5].max() < 1e-4
    assert err.max() < 1e-3


def sine_window_closed_form(b: float, w: float, th0: float, dur: float) -> tuple[float, ...]:
    """r.m.s., VDV and crest factor of ``b·sin(w t + th0)`` over ``0..dur`` (exact integrals)."""
    th1 = th0 + w * dur
    s2 = dur / 2 - (np.sin(2 * th1) - np.sin(2 * th0)) / (4 * w)
    s4 = 3 * dur / 8 - (np.sin(2 * th1) - np.sin(2 * th0)) / (4 * w) \
        + (np.sin(4 * th1) - np.sin(4 * th0)) / (32 * w)
    rms = b * np.sqrt(s2 / dur)
    return rms, b * s4**0.25, b / rms  # every window here holds a whole cycle, so a peak


@pytest.mark.parametrize("window_s", [7.0, 45.0])
@pytest.mark.parametrize("f_hz", PROTOCOL_HZ)
def test_pure_sine_window_figures_within_0p2_percent(f_hz: float, window_s: float) -> None:
    """A window cut from a record weighted from SETTLE_S or more before it: r.m.s., VDV and crest
    factor of a pure sine within 0.2 % of the closed forms, for non-integer cycles (the window
    and the drive off the protocol's grid) as for whole ones."""
    rng = np.random.default_rng(int(f_hz * 10 + window_s))
    amp = (2 * np.pi * f_hz) ** 2 * 0.003  # the study's 3 mm drive, m/s²
    lead = SETTLE_S + 1.7
    for f in (f_hz, f_hz * 1.0013):  # on the grid; off it (a motor a little fast)
        for dur in (window_s, round(window_s * f) / f):  # non-integer and whole cycles
            ph0 = float(rng.uniform(0, 2 * np.pi))
            t = np.arange(int((lead + dur + 3.0) * FS)) / FS
            aw = wk_weight(amp * np.sin(2 * np.pi * f * t + ph0), FS)
            i0 = round(lead * FS)
            win = aw[i0:i0 + round(dur * FS)]
            wz = complex(weighting_response(f)[()])
            want = sine_window_closed_form(amp * abs(wz), 2 * np.pi * f,
                                           2 * np.pi * f * i0 / FS + ph0 + float(np.angle(wz)),
                                           win.size / FS)
            got = (weighted_rms(win), vdv(win, FS), crest_factor(win))
            for name, g, w in zip(("rms", "vdv", "crest"), got, want, strict=True):
                assert g == pytest.approx(w, rel=0.002), (name, f, dur)
            if dur * f == round(dur * f):
                assert crest_factor(win) == pytest.approx(np.sqrt(2), rel=0.002)


@pytest.mark.parametrize("window_s", [7.0, 45.0])
@pytest.mark.parametrize("f_hz", PROTOCOL_HZ)
def test_steady_weighting_of_a_window_alone(f_hz: float, window_s: float) -> None:
    """A window with nothing before it, weighted as whole periods of the drive: the steady
    state's r.m.s., VDV (over those whole cycles) and crest factor √2 within 0.2 %, for windows
    of non-integer cycles and drives off the grid (cycles that are not whole samples)."""
    amp = (2 * np.pi * f_hz) ** 2 * 0.003
    for f in (f_hz, f_hz * 1.0013, f_hz * 0.9991):
        t = np.arange(int(window_s * FS)) / FS
        aw, fs_aw = steady_weight(amp * np.sin(2 * np.pi * f * t + 0.7), FS, f)
        b = amp * abs(weighting_response(f)[()])
        cycles_s = np.floor((t.size - 1) / FS * f) / f
        assert aw.size / fs_aw == pytest.approx(cycles_s, rel=1e-12)
        assert weighted_rms(aw) == pytest.approx(b / np.sqrt(2), rel=0.002)
        assert vdv(aw, fs_aw) == pytest.approx(b * (3 * cycles_s / 8) ** 0.25, rel=0.002)
        assert crest_factor(aw) == pytest.approx(np.sqrt(2), rel=0.002)


def test_long_record_blocks_equal_one_fft(monkeypatch: pytest.MonkeyPatch) -> None:
    """The blockwise weighting of a long record equals one FFT of the whole record."""
    monkeypatch.setattr(iso2631, "_BLOCK", 1 << 14)  # small blocks: the same code, cheaper
    rng = np.random.default_rng(3)
    fs = 200.0
    n = 100_003  # four blocks
    noise = signal.sosfilt(signal.butter(2, 21.0, fs=fs, output="sos"), rng.normal(size=n))
    x = noise + np.sin(2 * np.pi * 2.3 * np.arange(n) / fs)  # a sensor's band, as simulated
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    spec = np.fft.rfft(x, nfft) * weighting_response(np.fft.rfftfreq(nfft, 1 / fs))
    spec[0] = 0
    ref = np.fft.irfft(spec, nfft)[:n]
    assert np.max(np.abs(wk_weight(x, fs) - ref)) < 1e-6 * np.max(np.abs(ref))


def test_start_up_transient_is_gone_after_settle_s() -> None:
    t = np.arange(int(30 * FS)) / FS
    for f in (1.0, 3.0, 5.0):
        x = np.sin(2 * np.pi * f * t)
        wz = weighting_response(f)[()]
        steady = abs(wz) * np.sin(2 * np.pi * f * t + np.angle(wz))
        err = np.abs(wk_weight(x, FS) - steady)
        after = t >= SETTLE_S
        assert err[after][: -int(FS)].max() < 1e-5  # the record's last second meets its end
        assert err[~after].max() > 1e-3  # there is a transient to wait for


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
