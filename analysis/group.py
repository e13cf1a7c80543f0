"""Cohort statistics over sessions: paired tests of each posture's peak against a0,
per-frequency paired tests (Holm), Pearson matrix of posture curves, model comparison.

All statistics come from ``scipy.stats``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from scipy import stats

from analysis import session_report as sr
from analysis.trials import LOCATIONS, AnalysisError, SessionAnalysis, analyze_session, merge

ESTIMATORS = ("peak_ratio", "lockin", "h1")


class GroupError(Exception):
    """The sessions cannot be analysed together (the message says why)."""


@dataclass
class GroupAnalysis:
    """A cohort: per-subject curves and peaks, and the statistics over subjects."""

    subjects: dict[str, SessionAnalysis]
    protocol: str
    curves: pd.DataFrame  #: per subject: subject, posture, frequency_hz, estimator, location, ...
    subject_peaks: pd.DataFrame
    tests: pd.DataFrame
    per_frequency: pd.DataFrame
    pearson: dict[str, Any]
    model: pd.DataFrame
    fit: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def n_subjects(self) -> int:
        """Number of subjects."""
        return len(self.subjects)

    def mean_curves(self) -> pd.DataFrame:
        """Cohort mean ± SD of the subjects' mean curves (n = subjects)."""
        g = self.curves.groupby(["posture", "frequency_hz", "estimator", "location"])
        out = g["stht_mean"].agg(stht_mean="mean", stht_sd="std", n="count").reset_index()
        out["stht_sd"] = out["stht_sd"].fillna(0.0)
        return out


def holm(p: np.ndarray) -> np.ndarray:
    """Holm step-down adjusted P values (NaN stay NaN)."""
    p = np.asarray(p, np.float64)
    out = np.full_like(p, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    order = ok[np.argsort(p[ok])]
    m = len(order)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out


def _paired(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Wilcoxon signed-rank (two-sided), paired t and effect sizes of paired ``a`` vs ``b``."""
    d = a - b
    nan = float("nan")
    res = {"n": float(d.size), "wilcoxon_p": nan, "wilcoxon_w": nan, "ttest_p": nan,
           "ttest_t": nan, "cohen_dz": nan, "rank_biserial": nan}
    if d.size < 2:
        return res
    if np.any(d != 0):
        w = stats.wilcoxon(a, b, alternative="two-sided")
        res["wilcoxon_w"], res["wilcoxon_p"] = float(w.statistic), float(w.pvalue)
        r = stats.rankdata(np.abs(d[d != 0]))
        pos, neg = float(r[d[d != 0] > 0].sum()), float(r[d[d != 0] < 0].sum())
        res["rank_biserial"] = (pos - neg) / (pos + neg)
    sd = float(np.std(d, ddof=1))
    if sd > 0:
        t = stats.ttest_rel(a, b)
        res["ttest_t"], res["ttest_p"] = float(t.statistic), float(t.pvalue)
        res["cohen_dz"] = float(np.mean(d) / sd)
    return res


def _mark(p: float) -> str:
    return "**" if p < 0.01 else "*" if p < 0.05 else ""


def load_cohort(paths: list[str]) -> tuple[dict[str, SessionAnalysis], str, list[str]]:
    """Analyse every session and merge those of one subject; refuse mixed protocols."""
    by_subject: dict[str, list[SessionAnalysis]] = {}
    protocols: dict[str, list[str]] = {}
    warnings: list[str] = []
    for p in paths:
        try:
            an = analyze_session(p)
        except AnalysisError as exc:
            raise GroupError(str(exc)) from None
        by_subject.setdefault(an.subject, []).append(an)
        protocols.setdefault(an.protocol, []).append(p)
        warnings += [f"{p}: {w}" for w in an.warnings]
    if len(protocols) > 1:
        desc = "; ".join(f"{k or '?'}: {', '.join(v)}" for k, v in protocols.items())
        raise GroupError(f"the sessions were recorded with different protocols ({desc}); "
                         "analyse each protocol's sessions separately")
    subjects = {s: merge(v) for s, v in sorted(by_subject.items())}
    return subjects, next(iter(protocols)), warnings


def analyze_group(paths: list[str], *, fit_model: bool = True) -> GroupAnalysis:
    """Cohort statistics over the session files ``paths`` (at least two subjects)."""
    subjects, protocol, warnings = load_cohort(paths)
    if len(subjects) < 2:
        raise GroupError(f"paired statistics need at least two subjects; got {len(subjects)} "
                         f"({', '.join(subjects)})")
    curves = pd.concat([an.curves().assign(subject=s) for s, an in subjects.items()],
                       ignore_index=True)
    curves = curves[curves.estimator.isin(ESTIMATORS)]
    peaks = pd.concat([an.peaks().assign(subject=s) for s, an in subjects.items()],
                      ignore_index=True)
    peaks = peaks[peaks.estimator.isin(ESTIMATORS)]
    subject_peaks = peaks[["subject", "posture", "estimator", "location", "peak",
                           "resonance_hz"]].reset_index(drop=True)
    postures = sorted(set(peaks.posture))
    if "a0" not in postures:
        raise GroupError("no a0 (reference posture) trials in the sessions: nothing to compare")
    tests = []
    for post in postures:
        if post == "a0":
            continue
        for est in ESTIMATORS:
            for loc in LOCATIONS:
                sel = subject_peaks[(subject_peaks.estimator == est)
                                    & (subject_peaks.location == loc)]
                wide = sel.pivot(index="subject", columns="posture", values="peak")
                if post not in wide:
                    continue
                wide = wide[["a0", post]].dropna()
                a0, p = wide["a0"].to_numpy(), wide[post].to_numpy()
                red = 100.0 * (a0 - p) / a0
                row: dict[str, Any] = {"posture": post, "vs": "a0", "estimator": est,
                                       "location": loc, **_paired(p, a0),
                                       "mean_peak": float(np.mean(p)),
                                       "mean_peak_a0": float(np.mean(a0)),
                                       "mean_reduction_pct": float(np.mean(red))}
                if red.size >= 2 and np.std(red) > 0:
                    ci = stats.ttest_1samp(red, 0.0).confidence_interval(0.95)
                    row["reduction_ci_low"], row["reduction_ci_high"] = ci.low, ci.high
                else:
                    row["reduction_ci_low"] = row["reduction_ci_high"] = float("nan")
                tests.append(row)
    per_freq = _per_frequency(curves, postures)
    pearson = _pearson(curves)
    model, fit = _model_comparison(curves, postures, fit_model, warnings)
    return GroupAnalysis(subjects, protocol, curves.reset_index(drop=True), subject_peaks,
                         pd.DataFrame(tests), per_freq, pearson, model, fit, warnings)


def _per_frequency(curves: pd.DataFrame, postures: list[str]) -> pd.DataFrame:
    """Paired tests of each posture vs a0 at each frequency (head), Holm-corrected per family."""
    rows = []
    for est in ("lockin", "peak_ratio"):
        c = curves[(curves.estimator == est) & (curves.location == "head")]
        wide = c.pivot_table(index=["subject", "frequency_hz"], columns="posture",
                             values="stht_mean")
        for post in postures:
            if post == "a0" or post not in wide:
                continue
            fam = []
            for f, g in wide[["a0", post]].dropna().groupby(level="frequency_hz"):
                a, b = g[post].to_numpy(), g["a0"].to_numpy()
                fam.append({"posture": post, "vs": "a0", "estimator": est, "location": "head",
                            "frequency_hz": float(f),  # type: ignore[arg-type]
                            "mean_difference": float(np.mean(a - b)),
                            **_paired(a, b)})
            if fam:
                for key in ("wilcoxon_p", "ttest_p"):
                    adj = holm(np.array([r[key] for r in fam]))
                    for r, v in zip(fam, adj, strict=True):
                        r[key + "_holm"] = float(v)
                rows += fam
    return pd.DataFrame(rows)


def _pearson(curves: pd.DataFrame) -> dict[str, Any]:
    """Pearson r between cohort-mean posture curves (head), with P values and marks."""
    out: dict[str, Any] = {}
    for est in ESTIMATORS:
        c = curves[(curves.estimator == est) & (curves.location == "head")]
        mean = c.groupby(["frequency_hz", "posture"])["stht_mean"].mean().unstack().dropna()
        posts = list(mean.columns)
        n = len(posts)
        r = np.full((n, n), np.nan)
        p = np.full((n, n), np.nan)
        for i in range(n):
            for j in range(n):
                if len(mean) >= 3:
                    res = stats.pearsonr(mean[posts[i]], mean[posts[j]])
                    r[i, j], p[i, j] = float(res.statistic), float(res.pvalue)
        out[est] = {"postures": posts, "location": "head", "n_frequencies": len(mean),
                    "r": r.tolist(), "p": p.tolist(),
                    "marks": [[_mark(v) if i != j else "" for j, v in enumerate(row)]
                              for i, row in enumerate(p.tolist())]}
    return out


def _model_comparison(curves: pd.DataFrame, postures: list[str], fit_model: bool,
                      warnings: list[str]) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Measured cohort peaks and reductions beside the model's, nominal and fitted to a0."""
    from analysis.model.params import nominal_parameters
    from analysis.model.response import stht

    c = curves[curves.location == "head"]
    mean = c.groupby(["estimator", "posture", "frequency_hz"])["stht_mean"].mean()
    freqs = np.array(sorted(set(c.frequency_hz)))
    fine = np.linspace(freqs.min(), freqs.max(), 401)
    models: dict[str, Any] = {"nominal": nominal_parameters()}
    fit_info: dict[str, Any] = {}
    if fit_model:
        try:
            from analysis.model.fit import fit

            a0 = mean.loc[("lockin", "a0")]
            fr = fit(a0.index.to_numpy(), a0.to_numpy(), posture="a0")
            models["fitted"] = fr.params
            fit_info = {"posture": "a0", "estimator": "lockin", "names": list(fr.names),
                        "values": list(fr.values), "stderr": list(fr.stderr),
                        "r_squared": fr.r_squared, "success": fr.success}
        except Exception as exc:  # a failed fit must not lose the rest of the report
            warnings.append(f"model fit to the cohort failed: {exc}")
    rows = []
    for label, params in models.items():
        mpk = {p: float(np.abs(stht(params, p, fine)).max()) for p in postures}
        for est in ESTIMATORS:
            for post in postures:
                if (est, post) not in mean.index:
                    continue
                m = mean.loc[(est, post)]
                peak, m0 = float(m.max()), float(mean.loc[(est, "a0")].max())
                red = 100 * (m0 - peak) / m0
                mred = 100 * (mpk["a0"] - mpk[post]) / mpk["a0"]
                rows.append({"model": label, "estimator": est, "posture": post,
                             "measured_peak": peak, "measured_resonance_hz": float(m.idxmax()),
                             "model_peak": mpk[post],
                             "model_resonance_hz": float(
                                 fine[np.argmax(np.abs(stht(params, post, fine)))]),
                             "measured_reduction_pct": red, "model_reduction_pct": mred,
                             "reduction_difference_pct": red - mred})
    return pd.DataFrame(rows), fit_info


# --- outputs ------------------------------------------------------------------------------


def fig_group_curves(g: GroupAnalysis) -> bytes:
    """Cohort mean ± SD head curves per posture (lock-in and peak ratio)."""
    mc = g.mean_curves()
    fig, axes = plt.subplots(1, 2, figsize=(7.6, 3.0), sharey=True)
    for ax, est in zip(axes, ("lockin", "peak_ratio"), strict=True):
        for post in sorted(set(mc.posture)):
            c = mc[(mc.posture == post) & (mc.estimator == est) & (mc.location == "head")]
            c = c.sort_values("frequency_hz")
            ax.plot(c.frequency_hz, c.stht_mean, marker="o", ms=3,
                    color=sr.POSTURE_COLORS.get(post), label=post)
            ax.fill_between(c.frequency_hz, c.stht_mean - c.stht_sd, c.stht_mean + c.stht_sd,
                            color=sr.POSTURE_COLORS.get(post), alpha=0.12, lw=0)
        ax.set_title(f"{'lock-in' if est == 'lockin' else 'peak ratio (study)'}, "
                     f"n = {g.n_subjects}")
        ax.set_xlabel("frequency (Hz)")
    axes[0].set_ylabel("head STHT (mean ± SD)")
    axes[0].legend()
    fig.tight_layout()
    return sr._png(fig)


def fig_reductions(g: GroupAnalysis) -> bytes:
    """Mean peak reduction vs a0 with 95 % CI, per posture and estimator (head)."""
    t = g.tests[g.tests.location == "head"]
    posts = sorted(set(t.posture))
    fig, ax = plt.subplots(figsize=(5.0, 3.0))
    width = 0.8 / len(ESTIMATORS)
    colors = {"peak_ratio": "tab:red", "lockin": "black", "h1": "tab:blue"}
    for k, est in enumerate(ESTIMATORS):
        e = t[t.estimator == est].set_index("posture").reindex(posts)
        x = np.arange(len(posts)) + (k - 1) * width
        lo = (e.mean_reduction_pct - e.reduction_ci_low).fillna(0)
        hi = (e.reduction_ci_high - e.mean_reduction_pct).fillna(0)
        ax.bar(x, e.mean_reduction_pct, width, yerr=[lo, hi], capsize=2, color=colors[est],
               alpha=0.8, label=est)
    m = g.model[(g.model.model == "nominal") & (g.model.estimator == "lockin")]
    m = m.set_index("posture").reindex(posts)
    ax.scatter(np.arange(len(posts)) + 0.45, m.model_reduction_pct, marker="_", s=200,
               color="tab:green", label="model (nominal)", zorder=3)
    ax.axhline(0, color="0.4", lw=0.8)
    ax.set_xticks(np.arange(len(posts)), posts)
    ax.set_ylabel("peak reduction vs a0 (%)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return sr._png(fig)


@dataclass
class GroupReport:
    """What ``write_group_report`` produced, and the printed table."""

    out_dir: Path
    html: Path
    files: list[Path]
    table: pd.DataFrame


def summary_table(g: GroupAnalysis) -> pd.DataFrame:
    """The printed table: head peak reductions vs a0 with P values, per estimator."""
    t = g.tests[(g.tests.location == "head")]
    t = t[["posture", "estimator", "mean_peak", "mean_reduction_pct", "reduction_ci_low",
           "reduction_ci_high", "wilcoxon_p", "ttest_p", "cohen_dz"]].reset_index(drop=True)
    return t.rename(columns={"estimator": "est", "mean_peak": "peak",
                             "mean_reduction_pct": "red%", "reduction_ci_low": "ci_lo",
                             "reduction_ci_high": "ci_hi", "wilcoxon_p": "p_wilc",
                             "ttest_p": "p_t", "cohen_dz": "dz"})


def write_group_report(g: GroupAnalysis, out_dir: str | Path,
                       session_links: dict[str, str] | None = None) -> GroupReport:
    """Write subject_peaks.csv, group_stats.json, figures and group_report.html."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "subject_peaks.csv", out / "group_stats.json", out / "per_frequency.csv"]
    g.subject_peaks.to_csv(files[0], index=False)
    stats_json = sr._jsonable({
        "protocol": g.protocol, "subjects": list(g.subjects), "warnings": g.warnings,
        "tests": g.tests.to_dict(orient="records"),
        "per_frequency": g.per_frequency.to_dict(orient="records"),
        "pearson": g.pearson, "model": g.model.to_dict(orient="records"), "fit": g.fit})
    files[1].write_text(json.dumps(stats_json, indent=2))
    g.per_frequency.to_csv(files[2], index=False)
    figs = {"fig_group_curves.png": fig_group_curves(g), "fig_reductions.png": fig_reductions(g)}
    for name, png in figs.items():
        (out / name).write_bytes(png)
        files.append(out / name)
    table = summary_table(g)
    pe = g.pearson.get("lockin", {})
    pm = pd.DataFrame([[f"{r:.3f}{m}" if math.isfinite(r) else "–" for r, m in zip(rr, mm,
                        strict=True)] for rr, mm in zip(pe.get("r", []), pe.get("marks", []),
                       strict=True)], columns=pe.get("postures", []))
    pm.insert(0, "posture", pe.get("postures", []))
    pf = g.per_frequency
    sig = pf[(pf.estimator == "lockin") & (pf.ttest_p_holm < 0.05)] if len(pf) else pf
    links = "".join(f"<li><a href='{h}'>{s}</a></li>" for s, h in (session_links or {}).items())
    sections = [
        ("Cohort", f"<p>{g.n_subjects} subjects ({', '.join(g.subjects)}), protocol "
                   f"<b>{g.protocol or '?'}</b>.</p>"
         + "".join(f"<p class='warn'>{w}</p>" for w in g.warnings)
         + (f"<ul>{links}</ul>" if links else "")),
        ("Peak reduction vs a0 (head)", sr._table_html(table)
         + "<p class='note'>Wilcoxon matched-pairs signed-rank (two-tailed) and paired t-test "
           "of each posture's peak against a0; Cohen's d<sub>z</sub>; 95 % CI of the mean "
           "reduction from a one-sample t.</p>" + sr.img(figs["fig_reductions.png"], "red")),
        ("Mean curves", sr.img(figs["fig_group_curves.png"], "curves")),
        ("Pearson correlation of posture curves (lock-in, head)", sr._table_html(pm)
         + "<p class='note'>* P &lt; 0.05, ** P &lt; 0.01. Curves that all rise with "
           "frequency correlate whatever their level: see the per-frequency tests.</p>"),
        ("Per-frequency paired tests (lock-in, head; Holm-corrected, P < 0.05)",
         sr._table_html(sig[["posture", "frequency_hz", "mean_difference", "ttest_p_holm",
                             "wilcoxon_p_holm", "cohen_dz"]]) if len(sig) else "<p>None.</p>"),
        ("Model comparison", sr._table_html(g.model)),
        ("All paired tests", sr._table_html(g.tests)),
    ]
    page = out / "group_report.html"
    page.write_text(sr.html_page(f"STHT cohort report ({g.n_subjects} subjects)", sections))
    files.append(page)
    return GroupReport(out, page, files, table)
