"""Cohort statistics on synthetic subjects whose drawn transfers imply known reductions."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from analysis.cli import app
from analysis.report.group import write_group_report
from analysis.statistics import GroupError, analyze_group, holm
from tests.analysis.synth import write_session

FREQS = (2.0, 3.0, 4.0)
# Drawn per subject below: a1 lowers the peak by 20 %, a2 by 10 %, a3 does nothing.
FACTOR = {"a0": 1.0, "a1": 0.8, "a2": 0.9, "a3": 1.0}


def _subject(seed: int):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    level = 1.5 + 0.3 * rng.random()
    jitter = {p: 1 + 0.01 * rng.normal() for p in FACTOR}

    def transfer(post: str, f: float) -> complex:
        return complex(level * FACTOR[post] * jitter[post] * (0.8 + 0.1 * f))
    return transfer


@pytest.fixture(scope="module")
def cohort(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    d = tmp_path_factory.mktemp("cohort")
    return [write_session(d / f"S{s}.mcap", _subject(s), postures=tuple(FACTOR), freqs=FREQS,
                          fs=200.0, hold_s=4.0, subject=f"S{s}", seed=s) for s in range(1, 7)]


def test_paired_tests_find_the_drawn_reductions(cohort: list[Path], tmp_path: Path) -> None:
    g = analyze_group([str(p) for p in cohort], fit_model=False)
    t = g.tests[(g.tests.estimator == "lockin") & (g.tests.location == "head")]
    t = t.set_index("posture")
    v: dict[str, dict[str, float]] = {c: {str(k): float(x) for k, x in t[c].items()}
                                      for c in t.columns if t[c].dtype.kind == "f"}
    assert v["mean_reduction_pct"]["a1"] == pytest.approx(20, abs=2)
    assert v["mean_reduction_pct"]["a2"] == pytest.approx(10, abs=2)
    assert v["wilcoxon_p"]["a1"] < 0.05
    assert v["ttest_p"]["a1"] < 0.01
    assert v["ttest_p"]["a2"] < 0.01
    assert v["ttest_p"]["a3"] > 0.01
    assert v["reduction_ci_low"]["a1"] < 20 < v["reduction_ci_high"]["a1"]
    rep = write_group_report(g, tmp_path)
    for name in ("fig_group_curves", "fig_reductions"):
        assert (tmp_path / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
        assert (tmp_path / f"{name}.pdf").read_bytes()[:5] == b"%PDF-"
    peaks = pd.read_csv(tmp_path / "subject_peaks.csv")
    assert list(peaks.columns) == ["subject", "posture", "estimator", "location", "peak",
                                   "resonance_hz", "at_band_edge"]
    js = json.loads((tmp_path / "group_stats.json").read_text())
    first = js["tests"][0]
    for key in ("posture", "vs", "estimator", "location", "wilcoxon_p", "ttest_p", "cohen_dz"):
        assert key in first
    assert len(js["pearson"]["lockin"]["r"]) == 4
    page = rep.html.read_text()
    summary = page.split("<h2>Cohort</h2>")[0]
    # the plain-language summary names the drawn reductions and their significance
    a1 = summary.split("<b>a1 head</b>")[1].split("</li>")[0]
    assert float(re.search(r"reduced by (-?[\d.]+) %", a1).group(1)) == pytest.approx(20, abs=2)  # type: ignore[union-attr]
    assert "not significant" not in a1
    a3 = summary.split("<b>a3 waist back</b>")[1].split("</li>")[0]
    assert "not significant" in a3
    # these curves rise to the top of the band: every peak is the band's edge, and it says so
    assert "edge of the tested band in 6 of 6 subjects" in a1
    assert "at the band edge in 6 of 6" in page
    # the published study's results stand beside this cohort's, by the study's own method
    published = page.split("<h2>Beside the published study</h2>")[1].split("<h2>")[0]
    study_a1 = g.tests[(g.tests.posture == "a1") & (g.tests.estimator == "peak_ratio")
                       & (g.tests.location == "head")].mean_reduction_pct.iloc[0]
    for text in ("3.45", "21", "2.0 Hz", "0.79–0.89", f"{study_a1:.1f}"):
        assert text in published, text
    for text in ("Wilcoxon", "Cohen", "Holm", "95 % CI", "Figure 2."):
        assert text in page, text
    assert list(rep.table.estimator.unique()) == ["study", "lock-in"]


def test_mixed_protocols_refused(cohort: list[Path], tmp_path: Path) -> None:
    other = write_session(tmp_path / "x.mcap", _subject(9), postures=("a0", "a1"),
                          freqs=(2.0,), fs=200.0, hold_s=4.0, subject="S9", protocol="paper")
    with pytest.raises(GroupError, match="different protocols"):
        analyze_group([str(cohort[0]), str(other)], fit_model=False)
    res = CliRunner().invoke(app, ["group", str(cohort[0]), str(other), "--out",
                                   str(tmp_path / "g")])
    assert res.exit_code == 2
    assert "different protocols" in res.output


def test_sessions_of_one_subject_are_merged(tmp_path: Path) -> None:
    tr = _subject(3)
    a = write_session(tmp_path / "a.mcap", tr, postures=("a0",), freqs=FREQS, fs=200.0,
                      hold_s=4.0, subject="S3")
    b = write_session(tmp_path / "b.mcap", tr, postures=("a1",), freqs=FREQS, fs=200.0,
                      hold_s=4.0, subject="S3")
    c = write_session(tmp_path / "c.mcap", _subject(4), postures=("a0", "a1"), freqs=FREQS,
                      fs=200.0, hold_s=4.0, subject="S4")
    g = analyze_group([str(a), str(b), str(c)], fit_model=False)
    assert g.n_subjects == 2
    assert set(g.subject_peaks[g.subject_peaks.subject == "S3"].posture) == {"a0", "a1"}


def test_one_subject_is_not_a_cohort(cohort: list[Path]) -> None:
    with pytest.raises(GroupError, match="at least two subjects"):
        analyze_group([str(cohort[0])], fit_model=False)


def test_holm_against_hand_values() -> None:
    # Holm: sorted p (0.01, 0.02, 0.04) × (3, 2, 1) = (0.03, 0.04, 0.04), monotone.
    assert np.allclose(holm(np.array([0.04, 0.01, 0.02])), [0.04, 0.03, 0.04])


def test_interior_peaks_are_not_called_band_edges(tmp_path: Path) -> None:
    def peaked(seed: int):  # type: ignore[no-untyped-def]
        level = 1.4 + 0.05 * seed

        def transfer(post: str, f: float) -> complex:
            return complex(level * FACTOR[post] * (1.0 - 0.05 * (f - 3.0) ** 2))
        return transfer
    paths = [str(write_session(tmp_path / f"S{s}.mcap", peaked(s), postures=("a0", "a1"),
                               freqs=FREQS, fs=200.0, hold_s=4.0, subject=f"S{s}", seed=s))
             for s in range(1, 4)]
    g = analyze_group(paths, fit_model=False)
    assert not g.subject_peaks.at_band_edge.any()
    assert set(g.subject_peaks.resonance_hz) == {3.0}
    page = write_group_report(g, tmp_path / "g").html.read_text()
    assert "edge of the tested band in" not in page
    assert "at the band edge in" not in page


def test_fit_table_says_which_parameters_the_data_determine() -> None:
    from analysis.report.group import fit_table
    # relative SE ≤ 20 % and no |correlation| with another parameter beyond 0.95
    corr = [[1.0, 0.5, 0.2, 0.1], [0.5, 1.0, 0.1, -0.3], [0.2, 0.1, 1.0, -0.97],
            [0.1, -0.3, -0.97, 1.0]]
    t = fit_table({"names": ["k40", "c24", "k24", "c40"],
                    "values": [51780.0, 261.1, 202300.0, 2627.0],
                    "stderr": [1300.0, 6000.0, 20000.0, 790.0], "correlation": corr})
    assert list(t["determined by the data"]) == ["yes", "no", "no", "no"]  # SE, corr, 30 %
    assert list(t["fitted value"]) == ["51780", "261.1", "202300", "2627"]
    assert list(t["unit"]) == ["N/m", "N·s/m", "N/m", "N·s/m"]
    assert list(t["relative error (%)"]) == ["3", "2298", "10", "30"]
    assert list(t["largest |correlation| (with)"])[2] == "0.970 (c40)"


def test_what_the_statistics_can_show_is_stated(cohort: list[Path], tmp_path: Path) -> None:
    """The exact Wilcoxon floor (2/2ⁿ, × m under Holm) in the tables and a sentence when it is
    above α; which peak each table shows; the sign of the effect sizes; the dose per subject."""
    from analysis.statistics import min_attainable_p

    assert min_attainable_p(8) == pytest.approx(0.0078125)
    assert min_attainable_p(8, 9) == pytest.approx(0.0703125)  # every value of the demo
    assert min_attainable_p(3, 9) == 1.0
    g = analyze_group([str(p) for p in cohort], fit_model=False)
    rep = write_group_report(g, tmp_path)
    pf = pd.read_csv(tmp_path / "per_frequency.csv")
    assert set(pf.min_attainable_p) == {2 / 2**6}
    assert set(pf.min_attainable_p_holm) == {3 * 2 / 2**6}  # 3 frequencies per posture
    assert (pf.wilcoxon_p_holm >= pf.min_attainable_p_holm - 1e-12).all()
    js = json.loads((tmp_path / "group_stats.json").read_text())
    floor = js["wilcoxon_floor"]
    assert floor["peak_tests_can_reach_alpha"]  # 0.031 < 0.05
    assert not floor["per_frequency_can_reach_alpha"]  # 0.094
    assert all(t["min_attainable_p"] == 2 / 2**6 for t in js["tests"])
    assert [e["subject"] for e in js["exposure"]] == [f"S{s}" for s in range(1, 7)]
    page = rep.html.read_text()
    assert "= 0.0938 ≥ 0.05: no single frequency can differ from a0" in page
    assert "cannot give a P below" not in page  # the peak tests can reach it
    for text in ("mean of the subjects' peaks", "peak of the cohort-mean curve",
                 "difference posture − a0: negative when the posture lowers the peak",
                 "Exposure (seat, ISO 2631-1 Wk)"):
        assert text in page, text
    # 4 subjects: not even the peak tests can reach α
    g5 = analyze_group([str(p) for p in cohort[:4]], fit_model=False)
    assert "2/2<sup>4</sup> = 0.125, so its peak tests cannot reach P &lt; 0.05" in \
        write_group_report(g5, tmp_path / "g5").html.read_text()
