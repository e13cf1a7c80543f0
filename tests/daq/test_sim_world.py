"""Physics of the simulated rig (daq.sim.world)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy import signal

from daq.clock import SimulatedClock
from daq.dsp.signals import G_M_S2
from daq.sim import SimWorld
from daq.sim.motor import PLATE_AMPLITUDE_M
from daq.sim.world import SEAT_NOISE_G, quantise_g
from daq.stream import PLACEMENTS


def sdof(posture: str, f: NDArray[np.float64]) -> NDArray[np.complex128]:
    """A test transmissibility: one damped mode at 3 Hz, lower when the head is supported."""
    r = np.asarray(f) / 3.0
    zeta = 0.25 if posture == "a0" else 0.6
    out: NDArray[np.complex128] = (1 + 2j * zeta * r) / (1 - r**2 + 2j * zeta * r)
    return out


def sine_fit(t_s: NDArray[np.float64], x: NDArray[np.float64], f_hz: float) -> complex:
    """Least-squares complex amplitude of x at f: x ~ Re(c e^{j w t}) + offset."""
    w = 2 * np.pi * f_hz
    basis = np.column_stack([np.cos(w * t_s), -np.sin(w * t_s), np.ones_like(t_s)])
    (a, b, _), *_ = np.linalg.lstsq(basis, x, rcond=None)
    return complex(a, b)


def running_world(f_hz: float = 2.0, posture: str = "a0", seed: int = 3) -> SimWorld:
    clock = SimulatedClock(5_000_000_000)
    w = SimWorld(clock, sdof, rate_hz=1600.0, seed=seed)
    w.set_posture(posture)
    w.motor.set_frequency(f_hz)
    w.motor.start()
    clock.sleep(3.0)  # past the start-up ramp
    return w


def steady_times(w: SimWorld, seconds: float = 4.0) -> NDArray[np.int64]:
    t0 = w.clock.now_ns()
    return t0 + np.arange(0, round(seconds * 1600)) * 625_000


def test_same_seeds_give_same_samples_whatever_the_request_sizes() -> None:
    a, b = running_world(seed=11), running_world(seed=11)
    for p in PLACEMENTS:
        whole = a.acc_counts(p, np.arange(10_000, 50_000))
        parts = np.concatenate([b.acc_counts(p, np.arange(s, min(s + 7_777, 50_000)))
                                for s in range(10_000, 50_000, 7_777)])
        np.testing.assert_array_equal(whole, parts)
    other = running_world(seed=12)
    assert not np.array_equal(a.acc_counts("seat", np.arange(1000)),
                              other.acc_counts("seat", np.arange(1000)))


@pytest.mark.parametrize(("f_hz", "posture"), [(1.5, "a0"), (3.0, "a0"), (4.5, "a1")])
def test_head_over_seat_at_drive_frequency_is_the_transmissibility(f_hz: float,
                                                                   posture: str) -> None:
    w = running_world(f_hz, posture)
    t = steady_times(w)
    ts = (t - t[0]) * 1e-9
    seat = sine_fit(ts, w.vertical_at_g("seat", t), f_hz)
    head = sine_fit(ts, w.vertical_at_g("head", t), f_hz)
    expected = complex(sdof(posture, np.array([f_hz]))[0])
    assert abs(head / seat) == pytest.approx(abs(expected), rel=1e-6)
    assert np.angle(head / seat) == pytest.approx(np.angle(expected), abs=1e-6)
    # Seat amplitude is (2 pi f)^2 A, the exciter's.
    assert abs(seat) == pytest.approx((2 * np.pi * f_hz) ** 2 * PLATE_AMPLITUDE_M / G_M_S2,
                                      rel=1e-6)


def test_forehead_and_backhead_average_to_the_head_centre_of_mass() -> None:
    w = running_world(2.5)
    t = steady_times(w, 2.0)
    fore, back = w.vertical_at_g("forehead", t), w.vertical_at_g("backhead", t)
    np.testing.assert_allclose((fore + back) / 2, w.vertical_at_g("head", t), atol=1e-12)
    assert np.max(np.abs(fore)) > 1.05 * np.max(np.abs(back))  # the head nods


def test_seat_equals_plate_up_to_small_noise() -> None:
    w = running_world(4.0)
    k = np.arange(20_000, 30_000)
    seat = w.vertical_motion_g("seat", k)
    plate_at_seat_times = w.vertical_at_g("plate", w.sample_times_ns("seat", k))
    diff = seat - plate_at_seat_times
    assert 0 < np.std(diff) < 0.002


def test_gravity_is_one_g_in_every_patch_frame_and_orientations_differ() -> None:
    clock = SimulatedClock()
    w = SimWorld(clock, sdof, seed=5)  # exciter never started: at rest
    k = np.arange(0, 16_000)
    means = {}
    for p in PLACEMENTS:
        f = w.specific_force_g(p, k)
        # The seat alone has a small vibration of its own, even with the motor off.
        tol = 5 * SEAT_NOISE_G if p == "seat" else 1e-12
        np.testing.assert_allclose(np.linalg.norm(f, axis=1), 1.0, atol=tol)
        counts = w.acc_counts(p, k).astype(np.float64) * 16 / 32768
        means[p] = counts.mean(axis=0)
        assert np.linalg.norm(means[p]) == pytest.approx(1.0, abs=1e-3)
        truth = np.array(w.truth()[f"gravity_in_patch.{p}"].split(), dtype=float)
        np.testing.assert_allclose(means[p], truth, atol=1e-3)
    assert np.linalg.norm(means["seat"] - means["plate"]) > 0.05


def butterworth2_power(f_hz: NDArray[np.float64], fc_hz: float) -> NDArray[np.float64]:
    """|H|^2 of an analogue 2nd-order Butterworth low-pass: the textbook form, not the code's."""
    out: NDArray[np.float64] = 1 / (1 + (np.asarray(f_hz) / fc_hz) ** 4)
    return out


def at_rest_noise(w: SimWorld, placement: str, n: int) -> NDArray[np.float64]:
    """Sensor noise of a patch at rest (exciter never started): measured minus gravity."""
    k = np.arange(0, n)
    return w.measured_g(placement, k) - w.specific_force_g(placement, k)


def test_sensor_noise_has_the_level_of_the_density_in_the_filter_bandwidth() -> None:
    w = SimWorld(SimulatedClock(), sdof, seed=2)
    assert w.bandwidth_hz("plate") == 21.0  # the part's factory default
    noise = at_rest_noise(w, "plate", 200_000)
    # Equivalent noise bandwidth of a 2nd-order Butterworth: pi / (2 sqrt 2) x fc.
    expected = 150e-6 * np.sqrt(np.pi / (2 * np.sqrt(2)) * 21.0)
    truth = w.truth()
    assert float(truth["noise_rms_g"]) == pytest.approx(expected, rel=0.01)
    assert float(truth["noise_rms_g.plate"]) == pytest.approx(expected, rel=0.01)
    assert float(truth["bandwidth_hz"]) == 21.0
    assert float(truth["noise_rms_unfiltered_g"]) == pytest.approx(150e-6 * np.sqrt(800))
    assert np.std(noise) == pytest.approx(expected, rel=0.04)


@pytest.mark.parametrize("bandwidth_hz", [21.0, 44.0])
def test_noise_spectrum_is_white_in_band_and_attenuated_above_as_designed(
        bandwidth_hz: float) -> None:
    w = SimWorld(SimulatedClock(), sdof, seed=4)
    w.set_bandwidth("forehead", bandwidth_hz)
    noise = at_rest_noise(w, "forehead", 160_000)
    f, pxx = signal.welch(noise, fs=1600.0, nperseg=4096, axis=0)
    psd = pxx.mean(axis=1)  # three axes, same filter
    density2 = (150e-6) ** 2  # one-sided g^2/Hz
    band = (f > 1) & (f < bandwidth_hz / 4)
    assert np.mean(psd[band]) == pytest.approx(density2, rel=0.08)
    for mult in (1.0, 2.0, 4.0):
        sel = np.abs(f - mult * bandwidth_hz) < 2.0
        designed = float(butterworth2_power(np.array([mult * bandwidth_hz]), bandwidth_hz)[0])
        assert np.mean(psd[sel]) / density2 == pytest.approx(designed, rel=0.3)
    far = f > 400
    assert np.mean(psd[far]) < 1e-3 * density2  # white noise would be 1000x this


def test_bandwidth_setting_changes_the_noise_from_then_on_only() -> None:
    clock = SimulatedClock()
    w = SimWorld(clock, sdof, seed=6)
    before = w.measured_g("backhead", np.arange(0, 40_000))
    clock.sleep(30.0)
    v = w.version
    w.set_bandwidth("backhead", 94.0)
    assert w.version > v  # devices redo what they generated ahead
    k_now = w.index_at("backhead", clock.now_ns())
    # Samples already taken keep their filter.
    np.testing.assert_array_equal(w.measured_g("backhead", np.arange(0, 40_000)), before)
    wide = w.measured_g("backhead", np.arange(k_now, k_now + 40_000))
    ratio = np.std(wide - wide.mean(axis=0)) / np.std(before - before.mean(axis=0))
    assert ratio == pytest.approx(np.sqrt(94.0 / 21.0), rel=0.08)
    assert float(w.truth()["bandwidth_hz.backhead"]) == 94.0
    assert float(w.truth()["noise_rms_g"]) == pytest.approx(
        150e-6 * np.sqrt(np.pi / (2 * np.sqrt(2)) * 94.0), rel=0.02)
    with pytest.raises(ValueError, match="bandwidth"):
        w.set_bandwidth("seat", 0.0)


def test_filtered_samples_do_not_depend_on_request_order_or_splits() -> None:
    def make() -> SimWorld:
        w = running_world(seed=21)
        w.set_bandwidth("seat", 5.0)  # the slowest filter: the longest warm-up
        return w

    a, b = make(), make()
    lo, hi = 16_000, 16_384 * 3 + 500  # across block edges, from just before the first
    whole = a.measured_g("seat", np.arange(lo, hi))
    rng = np.random.default_rng(0)
    cuts = np.sort(rng.choice(np.arange(lo + 1, hi), size=9, replace=False))
    pieces = np.split(np.arange(lo, hi), cuts)
    got = np.empty_like(whole)
    for piece in reversed(pieces):  # last first: nothing may rely on history
        got[piece - lo] = b.measured_g("seat", piece)
    np.testing.assert_array_equal(whole, got)
    scattered = rng.permutation(np.arange(lo, hi))[:500]
    np.testing.assert_array_equal(make().measured_g("seat", scattered), whole[scattered - lo])


@pytest.mark.parametrize("bandwidth_hz", [5.0, 21.0])
def test_the_filter_acts_on_the_drive_like_a_butterworth_and_keeps_ratios(
        bandwidth_hz: float) -> None:
    f_hz = 4.5
    w = running_world(f_hz, "a0")
    for p in PLACEMENTS:
        w.set_bandwidth(p, bandwidth_hz)
    k = np.arange(w.index_at("seat", w.clock.now_ns()), w.index_at("seat", w.clock.now_ns())
                  + 8 * 1600)
    t = w.sample_times_ns("seat", k)
    ts = (t - t[0]) * 1e-9
    ideal = sine_fit(ts, w.vertical_at_g("seat", t), f_hz)
    g_up = w.rotation["seat"][2]  # the patch axis along which vertical motion shows
    meas = sine_fit(ts, w.measured_g("seat", k) @ g_up, f_hz)
    r = f_hz / bandwidth_hz
    textbook = 1 / complex(1 - r**2, np.sqrt(2) * r)  # analogue 2nd-order Butterworth
    assert abs(meas / ideal) == pytest.approx(abs(textbook), rel=0.01)
    assert np.angle(meas / ideal) == pytest.approx(np.angle(textbook), abs=0.02)
    # The same filter on every patch: head over seat is still the transmissibility.
    kh = np.arange(w.index_at("forehead", t[0]), w.index_at("forehead", t[0]) + 8 * 1600)
    th = w.sample_times_ns("forehead", kh)
    gh = w.rotation["forehead"][2]
    head = sine_fit((th - t[0]) * 1e-9, w.measured_g("forehead", kh) @ gh, f_hz)
    ideal_head = sine_fit((th - t[0]) * 1e-9, w.vertical_at_g("forehead", th), f_hz)
    assert abs(head / meas) == pytest.approx(abs(ideal_head / ideal), rel=0.01)


def test_quantisation_is_int16_at_16_g_full_scale() -> None:
    counts = quantise_g(np.array([[1.0, -1.0, 0.0], [16.0, -16.0, 20.0],
                                  [0.7 / 2048, 0.2 / 2048, -30.0]]))
    assert counts.dtype == np.int16
    np.testing.assert_array_equal(counts, [[2048, -2048, 0], [32767, -32768, 32767],
                                           [1, 0, -32768]])


def test_exciter_ramps_and_keeps_phase_across_frequency_changes() -> None:
    clock = SimulatedClock()
    w = SimWorld(clock, sdof)
    ex = w.motor
    ex.set_frequency(2.0)
    ex.start()
    assert ex.running
    t_start = clock.now_ns()
    clock.sleep(0.5)
    assert 0.2 < ex.envelope(np.array([clock.now_ns()]))[0] < 0.5
    clock.sleep(2.0)
    assert ex.envelope(np.array([clock.now_ns()]))[0] == 1.0
    t_change = clock.now_ns() + 123_457
    clock.advance_ns(123_457)
    ex.set_frequency(3.5)
    _, ph = ex.segments(np.array([t_change - 1, t_change], dtype=np.int64))
    assert abs(np.sin(ph[1]) - np.sin(ph[0])) < 1e-6
    assert ex.frequency_hz == 3.5
    clock.sleep(1.0)
    ex.stop()
    clock.sleep(ex.ramp_s + 0.01)
    assert not ex.running
    assert ex.envelope(np.array([clock.now_ns(), t_start]))[0] == 0.0


def test_posture_change_changes_the_head_response() -> None:
    w = running_world(3.0, "a0")
    t = steady_times(w, 2.0)
    ts = (t - t[0]) * 1e-9
    a0 = abs(sine_fit(ts, w.vertical_at_g("head", t), 3.0))
    w.clock.sleep(2.0)  # t is now in the past
    w.set_posture("a1")
    t1 = steady_times(w, 2.0)
    a1 = abs(sine_fit((t1 - t1[0]) * 1e-9, w.vertical_at_g("head", t1), 3.0))
    # Earlier samples keep the posture they were taken in.
    assert abs(sine_fit(ts, w.vertical_at_g("head", t), 3.0)) == pytest.approx(a0)
    ratio = abs(sdof("a1", np.array([3.0]))[0]) / abs(sdof("a0", np.array([3.0]))[0])
    assert a1 / a0 == pytest.approx(ratio, rel=1e-6)


def test_movement_artefact_only_inside_its_window() -> None:
    w = running_world(2.0)
    k0 = w.index_at("forehead", w.clock.now_ns())
    before = w.specific_force_g("forehead", np.arange(k0, k0 + 3200))
    w.inject("artefact", "forehead", at_s=0.5, duration_s=0.4, amplitude_g=2.0)
    after = w.specific_force_g("forehead", np.arange(k0, k0 + 3200))
    changed = np.flatnonzero(np.any(np.abs(after - before) > 1e-9, axis=1))
    assert len(changed) > 0
    t = w.sample_times_ns("forehead", np.arange(k0, k0 + 3200))[changed] - w.clock.now_ns()
    assert t.min() >= 0.5e9
    assert t.max() < 0.9e9
    assert np.max(np.abs(after - before)) > 1.0


def test_truth_has_what_validation_needs() -> None:
    w = SimWorld(SimulatedClock(), sdof, subject_seed=4, rate_hz=1600.0, seed=9)
    w.describe_subject({"mass_kg": "71.5", "k12": "130000"})
    truth = w.truth()
    assert truth["subject.mass_kg"] == "71.5"
    assert truth["seed"] == "9"
    assert truth["subject_seed"] == "4"
    assert float(truth["rate_hz"]) == 1600.0
    assert float(truth["noise_density_ug_rthz"]) == 150.0
    for p in PLACEMENTS:
        r = np.array(truth[f"orientation.{p}"].split(), dtype=float).reshape(3, 3)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-5)
    nominal = SimWorld(SimulatedClock(), sdof).truth()
    assert nominal["subject_seed"] == "nominal"
    assert nominal["nod_ratio"] != truth["nod_ratio"]


def test_unknown_fault_is_refused() -> None:
    w = SimWorld(SimulatedClock(), sdof)
    with pytest.raises(ValueError, match="unknown fault"):
        w.inject("explode", "seat")
