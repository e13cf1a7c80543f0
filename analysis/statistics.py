"""Cohort statistics over sessions: paired tests of each posture's peak against a0,
per-frequency paired tests (Holm), Pearson matrix of posture curves, model comparison.

All statistics come from ``scipy.stats``. Two peaks appear, and every table names which: the
*mean of the subjects' peaks* (each subject's peak is the maximum of that subject's curve; the
paired tests compare these) and the *peak of the cohort-mean curve* (the model comparison).
Effect sizes are of the paired difference posture − a0, so a reduction is negative.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from analysis.trials import LOCATIONS, AnalysisError, SessionAnalysis, analyze_session, merge

ESTIMATORS = ("peak_ratio", "lockin", "h1")


#: The significance level the reports mark and discuss.
ALPHA = 0.05


#: A fitted model parameter is "determined by the data" when its relative standard error is at
#: most this and its estimate correlates with no other fitted parameter's beyond ±MAX_CORR.
MAX_REL_SE = 0.20


MAX_CORR = 0.95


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


def min_attainable_p(n_nonzero: int, m: int = 1) -> float:
    """The smallest two-sided P the exact Wilcoxon signed-rank test can give with ``n_nonzero``
    non-zero paired differences, ``2 / 2ⁿ`` (all differences of one sign), times ``m`` under
    Holm over ``m`` tests (capped at 1). scipy uses the exact test up to 50 pairs."""
    return min(1.0, m * 2.0 / 2.0**n_nonzero) if n_nonzero > 0 else 1.0


def _paired(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Wilcoxon signed-rank (two-sided), paired t and effect sizes of paired ``a`` vs ``b``
    (effect sizes of ``a − b``: negative when ``a`` is lower)."""
    d = a - b
    nan = float("nan")
    res = {"n": float(d.size), "wilcoxon_p": nan, "wilcoxon_w": nan,
           "min_attainable_p": min_attainable_p(int(np.count_nonzero(d))), "ttest_p": nan,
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


def significance_mark(p: float) -> str:
    return "**" if p < 0.01 else "*" if p < 0.05 else ""


def load_cohort(
    sessions: Sequence[str | SessionAnalysis],
) -> tuple[dict[str, SessionAnalysis], str, list[str]]:
    """Analyse every session (a path, or one already analysed) and merge those of one
    subject; refuse mixed protocols."""
    by_subject: dict[str, list[SessionAnalysis]] = {}
    protocols: dict[str, list[str]] = {}
    warnings: list[str] = []
    for item in sessions:
        if isinstance(item, SessionAnalysis):
            an, p = item, ", ".join(item.sources)
        else:
            p = item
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


def analyze_group(
    sessions: Sequence[str | SessionAnalysis], *, fit_model: bool = True
) -> GroupAnalysis:
    """Cohort statistics over session files or their analyses (at least two subjects)."""
    subjects, protocol, warnings = load_cohort(sessions)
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
                           "resonance_hz", "at_band_edge"]].reset_index(drop=True)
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
                for r in fam:  # the floor of the Holm-corrected Wilcoxon P of this family
                    r["min_attainable_p_holm"] = min(1.0, len(fam) * r["min_attainable_p"])
                rows += fam
    return pd.DataFrame(rows)


def wilcoxon_floor(g: GroupAnalysis) -> dict[str, Any]:
    """What the exact Wilcoxon test can show with this cohort: the smallest P it can give in the
    peak tests and, Holm-corrected, per frequency, and whether that is below ``ALPHA``."""
    def low(df: pd.DataFrame, col: str) -> float:
        return float(df[col].min()) if len(df) and col in df else float("nan")
    peak = low(g.tests, "min_attainable_p")
    per_f = low(g.per_frequency, "min_attainable_p_holm")
    m = (int(g.per_frequency.groupby(["posture", "estimator"]).size().max())
         if len(g.per_frequency) else 0)
    return {"alpha": ALPHA, "n_subjects": g.n_subjects, "min_attainable_p": peak,
            "per_frequency_tests": m, "per_frequency_min_attainable_p_holm": per_f,
            "peak_tests_can_reach_alpha": bool(peak < ALPHA),
            "per_frequency_can_reach_alpha": bool(per_f < ALPHA)}


def exposure_table(g: GroupAnalysis) -> pd.DataFrame:
    """Each subject's seat dose (VDV, m/s^1.75): the whole seat record and its split, the live
    guard's last reading and what a resumed session carried over (see ``SessionExposure``)."""
    rows = []
    for s, an in g.subjects.items():
        ex = an.exposure
        if ex is None:
            continue
        rows.append({"subject": s, "total": ex.total, "holds": ex.holds,
                     "holds_completed": ex.holds_completed, "outside_holds": ex.outside_holds,
                     "outside_holds_share_pct": ex.share_pct(ex.outside_holds),
                     "guard": ex.guard, "carried": ex.carried})
    return pd.DataFrame(rows, columns=["subject", "total", "holds", "holds_completed",
                                       "outside_holds", "outside_holds_share_pct", "guard",
                                       "carried"])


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
                    "marks": [[significance_mark(v) if i != j else "" for j, v in enumerate(row)]
                              for i, row in enumerate(p.tolist())]}
    return out


DETERMINED_RULE = (f"relative standard error at most {MAX_REL_SE:.0%} and no correlation with "
                   f"another fitted parameter beyond ±{MAX_CORR}")


def determined(values: Sequence[float], stderr: Sequence[float],
               correlation: Sequence[Sequence[float]]) -> list[bool]:
    """Whether the data determine each fitted parameter, by ``DETERMINED_RULE``."""
    out = []
    for i, (v, se) in enumerate(zip(values, stderr, strict=True)):
        rel = abs(se / v) if v else math.inf
        others = [abs(c) for j, c in enumerate(correlation[i]) if j != i] if correlation else []
        out.append(bool(rel <= MAX_REL_SE and all(c <= MAX_CORR for c in others)))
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
                        "correlation": [list(r) for r in fr.correlation],
                        "r_squared": fr.r_squared, "success": fr.success,
                        "determined": determined(fr.values, fr.stderr, fr.correlation),
                        "determined_rule": DETERMINED_RULE}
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


def ci95(x: np.ndarray) -> tuple[float, float]:
    """95 % t confidence interval of the mean of ``x`` (NaN with fewer than 2 values)."""
    x = x[np.isfinite(x)]
    if x.size < 2 or float(np.std(x)) == 0:
        m = float(np.mean(x)) if x.size else float("nan")
        return (m, m) if x.size >= 2 else (float("nan"), float("nan"))
    ci = stats.ttest_1samp(x, 0.0).confidence_interval(0.95)
    return float(ci.low), float(ci.high)
