"""Session analysis on real session files (SessionWriter → open_session) with a known transfer."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.report.session import write_session_report
from analysis.trials import AnalysisError, analyze_session, trial_results
from daq.events import Outcome
from daq.session import open_session
from tests.analysis.synth import write_session
from tests.daq.damage import DAMAGES, chunk_data_at, group_chunks, study_items, write_study

H = {"a0": 1.6 * np.exp(-0.4j), "a1": 1.2 * np.exp(-0.3j)}


def _transfer(post: str, f: float) -> complex:
    return complex(H[post] * (1 + 0.05 * (f - 2.0)))


@pytest.fixture(scope="module")
def session_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("s") / "s.mcap"
    return write_session(path, _transfer, freqs=(1.0, 2.0, 4.0), repeats=2, noise_g=0.002)


def test_lockin_and_h1_recover_the_known_transfer(session_file: Path) -> None:
    an = analyze_session(str(session_file))
    assert len(an.usable()) == 12
    for r in an.usable():
        h = _transfer(r.posture, r.frequency_hz)
        assert r.stht["lockin/head"] == pytest.approx(abs(h), rel=0.01)
        assert r.stht["h1/head"] == pytest.approx(abs(h), rel=0.02)
        for loc in ("forehead", "backhead"):  # the synthetic nod is in phase here
            assert r.phase_rad[loc] == pytest.approx(np.angle(h), abs=0.02)
        # the synthetic nod: forehead 10 % above, back of head 10 % below
        assert r.stht["lockin/forehead"] == pytest.approx(1.1 * abs(h), rel=0.01)
        assert r.f_plate_hz == pytest.approx(r.frequency_hz, abs=0.01)
        assert r.seat_plate_ratio == pytest.approx(1.0, abs=0.05)
        assert "frequency_off" not in r.flags


def test_head_is_the_mean_of_the_two_sensors_stht(tmp_path: Path) -> None:
    """The study's head: the mean of the forehead's and the back of the head's STHT, for every
    estimator; with a head that nods out of phase that is not the STHT of the averaged signals
    (|1 + n| + |1 − n|)/2 = 1.0066 here, where the signals' mean gives 1)."""
    nod = 0.2 * np.exp(-0.6j)
    path = write_session(tmp_path / "nod.mcap", _transfer, freqs=(2.0, 4.0), postures=("a0",),
                         noise_g=0.0002, nod=0.2, nod_phase_rad=0.6)
    an = analyze_session(str(path))
    study = (abs(1 + nod) + abs(1 - nod)) / 2
    for r in an.usable():
        for est in ("peak_ratio", "lockin", "h1", "rms_ratio"):
            mean = (r.stht[f"{est}/forehead"] + r.stht[f"{est}/backhead"]) / 2
            assert r.stht[f"{est}/head"] == pytest.approx(mean, rel=1e-12), est
        h = abs(_transfer(r.posture, r.frequency_hz))
        assert r.stht["lockin/head"] == pytest.approx(study * h, rel=0.002)
        assert r.stht["lockin/head"] / h - 1 > 0.004  # not the averaged signals' 1
        assert set(r.phase_rad) == set(r.coherence) == {"forehead", "backhead"}
    trials = an.trials_frame()
    for est in ("peak_ratio", "lockin", "h1", "rms_ratio"):
        mean = (trials[f"stht_{est}_forehead"] + trials[f"stht_{est}_backhead"]) / 2
        np.testing.assert_allclose(trials[f"stht_{est}_head"], mean, rtol=1e-12)


def test_peak_ratio_bias_is_measured(session_file: Path) -> None:
    an = analyze_session(str(session_file))
    bias = an.peak_ratio_bias()
    low = bias[(bias.frequency_hz == 1.0) & (bias.location == "head")]["bias_mean"].iloc[0]
    # 0.002 g noise against a 0.012 g drive at 1 Hz: the maxima ratio is pulled toward 1.
    assert low < -0.01


def test_curves_and_peaks(session_file: Path) -> None:
    an = analyze_session(str(session_file))
    c = an.curves()
    sel = c[(c.estimator == "lockin") & (c.location == "head") & (c.posture == "a0")]
    assert list(sel.n) == [2, 2, 2]
    pk = an.peaks().set_index(["posture", "estimator", "location"])
    assert pk.loc[("a0", "lockin", "head"), "resonance_hz"] == 4.0
    assert bool(pk.loc[("a0", "lockin", "head"), "at_band_edge"])
    expected = 100 * (1 - abs(_transfer("a1", 4.0)) / abs(_transfer("a0", 4.0)))
    assert pk.loc[("a1", "lockin", "head"), "reduction_vs_a0_pct"] == pytest.approx(expected,
                                                                                    abs=1.0)


def test_report_outputs(session_file: Path, tmp_path: Path) -> None:
    rep = write_session_report(analyze_session(str(session_file)), tmp_path)
    curves = pd.read_csv(tmp_path / "curves.csv")
    assert list(curves.columns) == ["posture", "frequency_hz", "estimator", "location",
                                    "stht_mean", "stht_sd", "n"]
    assert set(curves.estimator) == {"peak_ratio", "lockin", "h1"}
    trials = pd.read_csv(tmp_path / "trials.csv")
    assert len(trials) == 12
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["subject"] == "S01"
    html = rep.html.read_text()
    assert "data:image/png;base64," in html
    # the study's estimator is reported beside the better ones, under readable names
    for text in ("peak STHT, study (ratio of maxima)", "peak STHT, lock-in", "peak STHT, H1",
                 "a0 no backrest", "a1 head", "Methods", "Figure 1.", "(at band edge)"):
        assert text in html, text
    # numbers to a few significant figures, never a float's full repr
    assert not re.search(r"<td>[^<]*\d\.\d{5,}", html)
    assert rep.table["posture"].tolist() == ["a0", "a1"]
    for name in ("fig_locations", "fig_postures", "fig_model", "fig_exposure",
                 "fig_peak_ratio_bias"):
        assert (tmp_path / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
        assert (tmp_path / f"{name}.pdf").read_bytes()[:5] == b"%PDF-"  # vector, for a paper
        assert tmp_path / f"{name}.pdf" in rep.files


def test_missing_seat_sensor_is_refused(tmp_path: Path) -> None:
    path = write_session(tmp_path / "m.mcap", _transfer, freqs=(2.0,), postures=("a0",),
                         placements=("forehead", "backhead", "plate"))
    with pytest.raises(AnalysisError, match="seat"):
        analyze_session(str(path))


def test_missing_plate_still_analyses(tmp_path: Path) -> None:
    path = write_session(tmp_path / "p.mcap", _transfer, freqs=(2.0,), postures=("a0",),
                         placements=("forehead", "backhead", "seat"))
    an = analyze_session(str(path))
    assert any("plate" in w for w in an.warnings)
    assert an.usable()[0].stht["lockin/head"] == pytest.approx(abs(_transfer("a0", 2.0)),
                                                               rel=0.01)


def test_truncated_session_analyses_what_is_there(session_file: Path, tmp_path: Path) -> None:
    data = session_file.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    an = analyze_session(str(cut))
    assert an.truncated
    assert 0 < len(an.usable()) < 12
    assert any("truncated" in w for w in an.warnings)


def _numbers(an: object) -> dict[str, dict[str, float]]:
    return {r.trial_id: r.stht for r in an.usable()}  # type: ignore[attr-defined]


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A session as ``daq run`` writes one (raw bytes, preview, samples, events; 4 trials)."""
    return write_study(tmp_path_factory.mktemp("study") / "study.mcap",
                       study_items(trials=4, trial_s=8.0))


def test_damaged_session_says_so_and_keeps_the_other_trials(study: Path,
                                                            tmp_path: Path) -> None:
    intact = analyze_session(str(study))
    assert len(_numbers(intact)) == 4
    assert not any("damaged" in w for w in intact.warnings)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(DAMAGES["raw-chunk"](study, study.read_bytes()).data)
    an = analyze_session(str(bad))
    said = [w for w in an.warnings if w.startswith("the session file is damaged")]
    assert len(said) == 1, an.warnings
    assert "1 part could not be read" in said[0]
    assert "/raw/" in said[0]
    assert _numbers(an) == _numbers(intact)  # only raw bytes lost: every trial as before
    assert not any(s["damaged_samples"] for s in an.sensors)
    bad.write_bytes(DAMAGES["samples-chunk-50"](study, study.read_bytes()).data)
    an = analyze_session(str(bad))
    assert any("/samples/" in w for w in an.warnings if w.startswith("the session file is"))
    assert sum(s["damaged_samples"] for s in an.sensors) > 0
    page = write_session_report(an, tmp_path / "report").html.read_text()
    assert "in damaged parts of the file" in page  # the sensor table's column
    assert "the session file is damaged" in page


def test_trial_results_return_the_damage_their_reading_found(study: Path,
                                                             tmp_path: Path) -> None:
    """A helper process reads with its own copy of the session: what its reading found
    wrong (a chunk changed since the file was opened) travels back with its results."""
    path = tmp_path / "changing.mcap"
    data = study.read_bytes()
    path.write_bytes(data)
    session = open_session(path)
    assert session.indexed
    assert not session.damaged
    ci = group_chunks(path, "/samples/")[0]
    at = chunk_data_at(data, ci)
    with path.open("r+b") as f:  # the chunk's compressed bytes overwritten after opening
        f.seek(at)
        f.write(bytes(ci.compressed_size))  # type: ignore[attr-defined]
    done = [r for r in session.trials() if r.status == Outcome.COMPLETED]
    _results, damages = trial_results(session, done)
    assert [d.what.split(" (")[0] for d in damages] == ["chunk changed since the file was opened"]


SAMPLE = Path(__file__).parents[2] / "sample_data" / "demo_nominal_200hz.mcap"


def _lockin_tolerance(meta: dict[str, str], f_hz: float, gain: float, window_s: float) -> float:
    """Relative tolerance for a lock-in STHT: 1 %, or 3 standard errors where noise allows no less.

    A sine fit over T seconds of noise with one-sided density S (g²/Hz) has an amplitude standard
    error sqrt(S / T). The seat carries the sensor noise plus its own small vibration; the head is
    the mean of two sensors (half the noise power) at ``gain`` times the seat's amplitude. At 1 Hz
    the 3 mm drive is only 0.012 g, and an 8 s window makes that error about 0.5 %.
    """
    s_sensor = (float(meta["noise_density_ug_rthz"]) * 1e-6) ** 2
    bw = float(meta["bandwidth_hz"])
    s_seat = s_sensor + float(meta["seat_noise_g"]) ** 2 / bw  # its vibration, spread over the band
    a_seat = (2 * math.pi * f_hz) ** 2 * 3e-3 / 9.80665
    se = math.sqrt((s_seat / a_seat**2 + s_sensor / 2 / (gain * a_seat) ** 2) / window_s)
    return max(0.01, 3 * se)


@pytest.mark.slow
def test_nominal_sample_lockin_matches_the_model() -> None:
    """The committed sample (200 Hz): within 1 %, or 3 noise-limited standard errors at 1 Hz."""
    from analysis.model.params import nominal_parameters
    from analysis.model.response import stht
    from daq.session import open_session

    meta = open_session(str(SAMPLE)).metadata["simulation"]
    an = analyze_session(str(SAMPLE))
    c = an.curves()
    c = c[(c.estimator == "lockin") & (c.location == "head")]
    assert len(c) == 36  # 4 postures x 9 frequencies of protocols/demo.toml
    for post, f, v in zip(c.posture, c.frequency_hz, c.stht_mean, strict=True):
        model = abs(stht(nominal_parameters(), post, [f])[0])
        tol = _lockin_tolerance(meta, f, model, window_s=8.0)  # demo: 10 s hold, 2 s settle
        assert tol <= 0.02
        assert v == pytest.approx(model, rel=tol), (post, f, tol)
    bias = an.peak_ratio_bias()
    assert bias[bias.location == "head"].bias_mean.max() < 0  # the study's estimator reads low


def test_seat_dose_over_the_whole_record_and_its_split() -> None:
    """The seat record, weighted whole, against closed forms: a still start, a 2.5 Hz hold of
    30 s with 2 s ramps and a settle time before it, a rest, and a second hold after a pause in
    the samples (a restarted sensor), which restarts the weighting."""
    from types import SimpleNamespace

    from analysis.exposure import seat_exposure
    from daq.dsp.iso2631 import weighting_response

    fs, f, amp = 400.0, 2.5, 3.0  # m/s²
    t = np.arange(int(120 * fs)) / fs
    env = np.clip(np.minimum(t - 10, 52 - t) / 2.0, 0, 1)  # ramp up at 10 s, down from 50 s
    env += np.clip(np.minimum(t - 80, 112 - t) / 2.0, 0, 1)
    vert = env * amp * np.sin(2 * np.pi * f * t)
    keep = (t < 70) | (t >= 75)  # 5 s without samples
    t_ns = (t[keep] * 1e9).astype(np.int64)
    tilt = np.array([0.3, -0.2, 0.93])
    tilt /= np.linalg.norm(tilt)
    acc = np.outer(tilt, 1.0 + vert[keep] / 9.80665).astype(np.float32)

    def rec(start_s: float, hold_s: float | None, end_s: float, status: str) -> SimpleNamespace:
        return SimpleNamespace(trial_id=f"a0-{start_s:g}", attempt=1, posture="a0",
                               frequency_hz=f, status=status, start_ns=int(start_s * 1e9),
                               hold_start_ns=None if hold_s is None else int(hold_s * 1e9),
                               hold_end_ns=None if hold_s is None else int(end_s * 1e9),
                               end_ns=int(end_s * 1e9))
    records = [rec(8.0, 18.0, 48.0, "completed"), rec(78.0, 90.0, 110.0, "aborted"),
               rec(60.0, None, 61.0, "skipped")]
    ex = seat_exposure(t_ns, acc[0], acc[1], acc[2], records)
    b = amp * abs(weighting_response(f)[()])
    hold4 = lambda dur: b**4 * 3 * dur / 8  # noqa: E731  ∫ (b sin)⁴ dt over whole cycles
    assert ex.holds_completed == pytest.approx(hold4(30.0) ** 0.25, rel=0.002)
    assert ex.holds == pytest.approx((hold4(30.0) + hold4(20.0)) ** 0.25, rel=0.002)
    # outside the holds: 6 + 2 + 8 s at full amplitude (settle times, after hold 1's end), and
    # 4 ramps of 2 s, each ∫ (u/2)⁴ du = 2/5 of a full second's dose
    outside = hold4(16.0) + 4 * hold4(1.0) * 2 / 5
    assert ex.outside_holds == pytest.approx(outside ** 0.25, rel=0.01)
    assert ex.total**4 == pytest.approx(ex.holds**4 + ex.outside_holds**4, rel=1e-9)
    assert ex.gaps_s == pytest.approx(5.0, abs=0.01)
    assert ex.record_s == pytest.approx(115.0, abs=0.01)
    assert ex.share_pct(ex.holds) + ex.share_pct(ex.outside_holds) == pytest.approx(100.0)
    first, second, skipped = ex.attempts
    assert first.vdv_hold == pytest.approx(ex.holds_completed, rel=1e-12)
    # prompt to end: the ramp up and the settle time too
    assert first.vdv_attempt == pytest.approx((hold4(36.0) + hold4(1.0) * 2 / 5) ** 0.25,
                                              rel=0.01)
    assert (first.hold_start_s, first.end_s) == pytest.approx((18.0, 48.0), abs=0.01)
    assert second.status == "aborted"
    assert np.isnan(skipped.vdv_hold)
    assert skipped.vdv_attempt == 0.0  # the motor was off
    assert ex.curve_vdv[-1] == pytest.approx(ex.total, rel=1e-3)
    assert np.all(np.diff(ex.curve_vdv) >= 0)
