"""The report of a cohort: tables, figures and a self-contained HTML page of the group
analysis (``analysis.statistics``).
"""

from __future__ import annotations

import html
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from analysis import published
from analysis.report.figures import POSTURE_COLORS, XLABEL, YLABEL, Rendered, render
from analysis.report.format import (
    EST_LABEL,
    LOC_LABEL,
    fixed,
    jsonable,
    p_eq,
    posture_label,
    pval,
    sig,
)
from analysis.report.html import Figures, details, html_page, table_html
from analysis.statistics import (
    ALPHA,
    DETERMINED_RULE,
    ESTIMATORS,
    GroupAnalysis,
    ci95,
    determined,
    exposure_table,
    significance_mark,
    wilcoxon_floor,
)
from daq.dsp.iso2631 import VDV_ACTION, VDV_LIMIT

matplotlib.use("Agg")


#: Estimators shown in the group figures and printed table: the study's beside lock-in.
SHOWN = ("peak_ratio", "lockin")


def fig_group_curves(g: GroupAnalysis) -> Rendered:
    """Cohort mean ± SD head curves per posture (lock-in and the study's ratio of maxima)."""
    mc = g.mean_curves()
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 3.4), sharey=True)
    for ax, est in zip(axes, SHOWN[::-1], strict=True):
        posts = sorted(set(mc.posture))
        for k, post in enumerate(posts):
            c = mc[(mc.posture == post) & (mc.estimator == est) & (mc.location == "head")]
            c = c.sort_values("frequency_hz")
            color = POSTURE_COLORS.get(post)
            # a small horizontal dodge keeps the error bars of the postures apart
            dx = 0.04 * (k - (len(posts) - 1) / 2)
            ax.errorbar(c.frequency_hz + dx, c.stht_mean, c.stht_sd, marker="o", ms=3, capsize=2,
                        color=color, label=posture_label(post))
        ax.set_title(f"estimator: {EST_LABEL[est]}")
        ax.set_xlabel(XLABEL)
    axes[0].set_ylabel(YLABEL)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Head STHT per posture, mean ± SD across {g.n_subjects} subjects",
                 fontsize=10, fontweight="bold")
    fig.tight_layout()
    return render(fig)


def fig_reductions(g: GroupAnalysis) -> Rendered:
    """Mean peak reduction vs a0 with 95 % CI per posture, study estimator beside lock-in."""
    t = g.tests[g.tests.location == "head"]
    posts = sorted(set(t.posture))
    fig, ax = plt.subplots(figsize=(6.4, 3.3))
    width = 0.36
    for k, est in enumerate(SHOWN):
        e = t[t.estimator == est].set_index("posture").reindex(posts)
        x = np.arange(len(posts)) + (k - 0.5) * width
        lo = (e.mean_reduction_pct - e.reduction_ci_low).fillna(0).clip(lower=0)
        hi = (e.reduction_ci_high - e.mean_reduction_pct).fillna(0).clip(lower=0)
        ax.bar(x, e.mean_reduction_pct, width, yerr=[lo, hi], capsize=3,
               color=[POSTURE_COLORS.get(p) for p in posts],
               alpha=0.45 if est == "peak_ratio" else 0.9,
               hatch="//" if est == "peak_ratio" else None, edgecolor="0.2", lw=0.6,
               label=EST_LABEL[est])
    markers = {"nominal": ("_", "model, nominal parameters"),
               "fitted": ("x", "model, fitted to the cohort")}
    for name, (mk, lab) in markers.items():
        m = g.model[(g.model.model == name) & (g.model.estimator == "lockin")]
        if m.empty:
            continue
        m = m.set_index("posture").reindex(posts)
        ax.scatter(np.arange(len(posts)) + 0.5 * width + 0.22, m.model_reduction_pct,
                   marker=mk, s=120 if mk == "_" else 40, color="0.2", lw=2, label=lab,
                   zorder=3)
    ax.axhline(0, color="0.4", lw=0.8)
    ax.set_xticks(np.arange(len(posts)), [posture_label(p) for p in posts])
    ax.set_xlabel("Posture (vs a0 no backrest)")
    ax.set_ylabel("Head STHT peak reduction vs a0 (%),\nmean of the subjects'")
    ax.set_title(f"Peak reduction vs a0, mean and 95 % CI across {g.n_subjects} subjects",
                 fontsize=9.5, fontweight="bold")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    return render(fig)


@dataclass
class GroupReport:
    """What ``write_group_report`` produced, and the printed table."""

    out_dir: Path
    html: Path
    files: list[Path]
    table: pd.DataFrame


def summary_table(g: GroupAnalysis) -> pd.DataFrame:
    """The printed table: the mean of the subjects' head peaks and of their reductions vs a0,
    with 95 % CI and P values."""
    t = g.tests[(g.tests.location == "head") & g.tests.estimator.isin(SHOWN)]
    rows = []
    for r in t.to_dict(orient="records"):
        ci = (f"{r['reduction_ci_low']:.1f} to {r['reduction_ci_high']:.1f}"
              if math.isfinite(r["reduction_ci_low"]) else "–")
        rows.append({"posture": r["posture"], "estimator": "study" if r["estimator"] ==
                     "peak_ratio" else "lock-in", "mean peak": r["mean_peak"],
                     "red. %": r["mean_reduction_pct"], "95% CI %": ci,
                     "P Wilcoxon": r["wilcoxon_p"], "P t": r["ttest_p"]})
    return pd.DataFrame(rows)


def _mean_sd_ci(x: np.ndarray, digits: int = 3) -> str:
    x = x[np.isfinite(x)]
    if not x.size:
        return "–"
    lo, hi = ci95(x)
    ci = f" [{sig(lo, digits)}, {sig(hi, digits)}]" if math.isfinite(lo) else ""
    sd = f" ± {sig(float(np.std(x, ddof=1)), 2)}" if x.size > 1 else ""
    return f"{sig(float(np.mean(x)), digits)}{sd}{ci}"


def _head_lockin_peaks(g: GroupAnalysis, posture: str) -> pd.DataFrame:
    """Each subject's head peak of ``posture`` by lock-in: the rows the report's peak
    frequencies and band-edge marks come from."""
    sp = g.subject_peaks
    return sp[(sp.posture == posture) & (sp.location == "head") & (sp.estimator == "lockin")]


def _peaks_table(g: GroupAnalysis) -> pd.DataFrame:
    sp = g.subject_peaks[g.subject_peaks.location == "head"]
    rows = []
    for post in sorted(set(sp.posture)):
        row: dict[str, str] = {"posture": posture_label(post)}
        for est in ESTIMATORS:
            x = sp[(sp.posture == post) & (sp.estimator == est)]
            row[f"subjects' peak STHT, {EST_LABEL[est]}"] = _mean_sd_ci(
                x.peak.to_numpy(float))
        x = _head_lockin_peaks(g, post)
        edge = int(x.at_band_edge.astype(bool).sum())
        row["frequency of peak (Hz), lock-in"] = (
            _mean_sd_ci(x.resonance_hz.to_numpy(float), 2)
            + (f" — at the band edge in {edge} of {len(x)}" if edge else ""))
        row["subjects"] = str(len(x))
        rows.append(row)
    return pd.DataFrame(rows)


def _tests_table(t: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for r in t.to_dict(orient="records"):
        ci = (f"[{fixed(r['reduction_ci_low'])}, {fixed(r['reduction_ci_high'])}]"
              if math.isfinite(r["reduction_ci_low"]) else "–")
        rows.append({"posture": posture_label(r["posture"]),
                     "estimator": EST_LABEL.get(r["estimator"], r["estimator"]),
                     "location": LOC_LABEL.get(r["location"], r["location"]),
                     "n": str(int(r["n"])),
                     "mean of subjects' peaks (a0 → posture)": f"{sig(r['mean_peak_a0'])} → "
                                                               f"{sig(r['mean_peak'])}",
                     "mean of subjects' reductions (%)": fixed(r["mean_reduction_pct"]),
                     "95 % CI (%)": ci,
                     "Wilcoxon W": sig(r["wilcoxon_w"], 3),
                     "P (Wilcoxon)": pval(r["wilcoxon_p"]) + significance_mark(r["wilcoxon_p"]),
                     "smallest P attainable (Wilcoxon)": pval(r["min_attainable_p"]),
                     "paired t": sig(r["ttest_t"], 3),
                     "P (t)": pval(r["ttest_p"]) + significance_mark(r["ttest_p"]),
                     "Cohen's dz": sig(r["cohen_dz"], 3),
                     "rank-biserial r": sig(r["rank_biserial"], 3)})
    return pd.DataFrame(rows)


def _pearson_table(pe: dict[str, Any]) -> pd.DataFrame:
    posts = pe.get("postures", [])
    rows = []
    for post, rr, pp in zip(posts, pe.get("r", []), pe.get("p", []), strict=True):
        row = {"posture": posture_label(post)}
        for q, r, p in zip(posts, rr, pp, strict=True):
            cell = f"{r:.3f}{significance_mark(p)}" if math.isfinite(r) else "–"
            row[q] = "1" if q == post else cell
        rows.append(row)
    return pd.DataFrame(rows)


def _per_frequency_matrix(pf: pd.DataFrame, est: str) -> pd.DataFrame:
    """Mean difference posture − a0 per frequency, marked by its Holm-corrected paired t."""
    sel = pf[(pf.estimator == est)] if len(pf) else pf
    rows = []
    for post in sorted(set(sel.posture)) if len(sel) else []:
        row = {"posture": posture_label(post)}
        for r in sel[sel.posture == post].sort_values("frequency_hz").to_dict(orient="records"):
            row[f"{r['frequency_hz']:.1f} Hz"] = (f"{r['mean_difference']:+.3f}"
                                                  f"{significance_mark(r['ttest_p_holm'])}")
        rows.append(row)
    return pd.DataFrame(rows)


def _published_html(g: GroupAnalysis) -> str:
    """This cohort's results by the study's own method beside the published ones."""
    sp = g.subject_peaks
    sel = sp[(sp.location == "head") & (sp.estimator == "peak_ratio")]
    t = g.tests[(g.tests.location == "head") & (g.tests.estimator == "peak_ratio")]
    red = dict(zip(t.posture, t.mean_reduction_pct, strict=True))
    rows = []
    for post in sorted(set(published.PEAK_STHT) | set(sel.posture)):
        x = sel[sel.posture == post]
        rows.append({"posture": posture_label(post),
                     "published peak STHT": sig(published.PEAK_STHT.get(post), 3),
                     "this cohort: mean of subjects' peaks": sig(x.peak.mean(), 3)
                     if len(x) else "–",
                     "published reduction (%)": fixed(published.REDUCTION_PCT.get(post), 0)
                     if post in published.REDUCTION_PCT else "–",
                     "this cohort: mean of subjects' reductions (%)": fixed(red[post])
                     if post in red else "–"})
    a0 = sel[sel.posture == "a0"]
    r = g.pearson.get("peak_ratio", {}).get("r", [])
    off = [v for i, row in enumerate(r) for j, v in enumerate(row) if j > i and math.isfinite(v)]
    words = [f"The published a0 curve peaked at {published.A0_PEAK_HZ:.1f} Hz"]
    if len(a0):
        words.append(f"this cohort's at {a0.resonance_hz.mean():.1f} Hz on average")
    lo, hi = published.PEARSON_R
    text = "; ".join(words) + f". Published Pearson r between posture curves {lo}–{hi}"
    if off:
        text += f"; this cohort's {min(off):.2f}–{max(off):.2f}"
    simulated = all("simulation" in an.metadata for an in g.subjects.values())
    sim_note = (" This cohort was simulated from the 4-DOF model, so its curves follow the "
                "model, not the published subjects." if simulated else "")
    return ("<p>The study's method (ratio of maxima; head, the mean of the forehead's and the "
            "back of the head's STHT) on this cohort beside the results the study published "
            f"for its {published.SUBJECTS} subjects ('mean measured peak STHT'; its data are "
            f"not public): for plausibility only, the cohorts and rigs differ.{sim_note}</p>"
            + table_html(pd.DataFrame(rows)) + f"<p>{html.escape(text)}.</p>")


def fit_table(fit: dict[str, Any]) -> pd.DataFrame:
    """Fitted parameters with their standard errors, their largest correlation with another
    parameter, and whether the data determine them (``DETERMINED_RULE``)."""
    from analysis.model.params import ModelParams
    nominal = ModelParams()
    names, values, stderr = fit.get("names", []), fit.get("values", []), fit.get("stderr", [])
    corr = fit.get("correlation", [])
    rows = []
    for i, (name, v, se, ok) in enumerate(zip(names, values, stderr,
                                             determined(values, stderr, corr), strict=True)):
        rel = abs(se / v) if v else math.inf
        unit = "N/m" if name.startswith("k") else "N·s/m" if name.startswith("c") else "kg"
        others = [(abs(c), names[j]) for j, c in enumerate(corr[i] if corr else [])
                  if j != i and math.isfinite(c)]
        top = max(others, default=None)
        rows.append({"parameter": name, "unit": unit,
                     "nominal value": sig(getattr(nominal, name), 4),
                     "fitted value": sig(v, 4),
                     "standard error": sig(se, 2),
                     "relative error (%)": fixed(100.0 * rel, 0) if math.isfinite(rel)
                     else "–",
                     "largest |correlation| (with)": f"{top[0]:.3f} ({top[1]})" if top else "–",
                     "determined by the data": "yes" if ok else "no"})
    return pd.DataFrame(rows)


def _exposure_html(g: GroupAnalysis) -> str:
    ex = exposure_table(g)
    if ex.empty:
        return "<p>No seat data: no exposure figures.</p>"
    # a resumed session's own record misses part of the interrupted run: its guard has it all
    subject = ex.guard.where(ex.carried > 0, ex.total)
    worst = float(subject.max())
    verdict = ("below the EU action value" if worst < VDV_ACTION else
               "<span class='warn'>above the EU action value</span>" if worst < VDV_LIMIT else
               "<span class='warn'>above the EU limit value</span>")
    tab = pd.DataFrame({
        "subject": ex.subject, "VDV, whole session": [sig(v, 3) for v in subject],
        "holds": [sig(v, 3) for v in ex.holds],
        "of them completed trials'": [sig(v, 3) for v in ex.holds_completed],
        "outside the holds": [sig(v, 3) for v in ex.outside_holds],
        "outside, share of the dose (%)": [fixed(v) for v in ex.outside_holds_share_pct],
        "live guard's last reading": [sig(v, 3) for v in ex.guard]})
    return (f"<p>The largest dose any subject received at the seat: <b>{sig(worst, 3)} "
            f"m/s<sup>1.75</sup></b>, {verdict} (EU Directive 2002/44/EC: action value "
            f"{VDV_ACTION}, limit {VDV_LIMIT} m/s<sup>1.75</sup>). Every second of each session "
            "is counted, in trials or not, from the whole seat record; the split (VDV, "
            "m/s<sup>1.75</sup>; they add by fourth powers) shows how much came outside the "
            "holds: frequency lock, settle time, motor ramps, rests, and trials not "
            "completed.</p>" + table_html(tab))


def _fit_verdict(fp: pd.DataFrame) -> str:
    """What a reader may take from the fit, by how many parameters the data determine."""
    ok = list(fp.parameter[fp["determined by the data"] == "yes"])
    if len(ok) == len(fp):
        return ""
    which = ("none of the fitted parameters" if not ok else
             "only " + ", ".join(ok) + " of the fitted parameters")
    return (f"<p class='warn'>The data determine {which}: the fitted values are one of many "
            "sets that fit the a0 curve as well, so read the fit for the curve it draws, not "
            "for the parameters, and its reductions for the other postures (× in Figure 1) "
            "as depending on values the data do not fix.</p>")


def _model_table(m: pd.DataFrame) -> pd.DataFrame:
    m = m[m.estimator.isin(SHOWN)]
    rows = []
    for r in m.to_dict(orient="records"):
        a0 = r["posture"] == "a0"
        rows.append({"model": r["model"], "estimator": EST_LABEL[r["estimator"]],
                     "posture": posture_label(r["posture"]),
                     "peak of the cohort-mean curve": sig(r["measured_peak"]),
                     "model peak": sig(r["model_peak"]),
                     "its frequency (Hz)": fixed(r["measured_resonance_hz"], 1),
                     "model resonance (Hz)": fixed(r["model_resonance_hz"], 2),
                     "its reduction vs a0 (%)": "–" if a0 else fixed(
                         r["measured_reduction_pct"]),
                     "model reduction (%)": "–" if a0 else fixed(r["model_reduction_pct"]),
                     "difference (pp)": "–" if a0 else fixed(r["reduction_difference_pct"])})
    return pd.DataFrame(rows)


def _plain_summary(g: GroupAnalysis) -> str:
    t = g.tests[(g.tests.location == "head")].set_index(["posture", "estimator"])
    parts = [f"{g.n_subjects} subjects, protocol {html.escape(g.protocol or '?')}."]
    a0 = _head_lockin_peaks(g, "a0")
    if len(a0):
        parts.append(f"Without backrest (a0) the head STHT peaked at "
                     f"{sig(a0.peak.mean(), 3)} ± {sig(a0.peak.std(), 2)} (lock-in; "
                     f"mean ± SD of the subjects' peaks) at {a0.resonance_hz.mean():.1f} Hz on "
                     "average.")
    items = []
    for post in sorted({p for p, _ in t.index}):
        if (post, "lockin") not in t.index:
            continue
        r = t.loc[(post, "lockin")]
        s = t.loc[(post, "peak_ratio")] if (post, "peak_ratio") in t.index else None
        sig_t = math.isfinite(r.ttest_p) and r.ttest_p < ALPHA
        sig_w = math.isfinite(r.wilcoxon_p) and r.wilcoxon_p < ALPHA
        w_can = r.min_attainable_p < ALPHA
        verdict = ("significant (paired t and Wilcoxon, P &lt; 0.05)" if sig_t and sig_w else
                   "significant by paired t (the Wilcoxon test cannot reach P &lt; 0.05 with "
                   "these subjects)" if sig_t and not w_can else
                   "significant by paired t only" if sig_t else
                   "significant by Wilcoxon only" if sig_w else "not significant")
        ci = (f", 95 % CI {fixed(r.reduction_ci_low)} to {fixed(r.reduction_ci_high)} %"
              if math.isfinite(r.reduction_ci_low) else "")
        study = (f"; study method {fixed(s.mean_reduction_pct)} %" if s is not None else "")
        pk = _head_lockin_peaks(g, post)
        n_edge = int(pk.at_band_edge.astype(bool).sum())
        edge = (f"; its peak lies at the edge of the tested band in {n_edge} of {len(pk)} "
                "subjects, so this compares the largest values measured, not resonances"
                if n_edge else "")
        items.append(f"<li><b>{html.escape(posture_label(post))}</b>: peak reduced by "
                     f"{fixed(r.mean_reduction_pct)} %{ci} (mean of the subjects' "
                     f"reductions; lock-in{study}), {verdict} "
                     f"(P<sub>t</sub> {html.escape(p_eq(r.ttest_p))}, P<sub>W</sub> "
                     f"{html.escape(p_eq(r.wilcoxon_p))}){edge}.</li>")
    pf = g.per_frequency
    if len(pf):
        s = pf[(pf.estimator == "lockin") & (pf.ttest_p_holm < 0.05)]
        where = {p: ", ".join(f"{f:.1f}" for f in sorted(x.frequency_hz))
                 for p, x in s.groupby("posture")}
        if where:
            items.append("<li>Per frequency (paired t, Holm-corrected, P &lt; 0.05) postures "
                         "differ from a0 at: " + "; ".join(f"{p!s} {w} Hz" for p, w in
                                                          where.items()) + ".</li>")
        else:
            items.append("<li>No single frequency differs from a0 after Holm correction.</li>")
    note = "".join(f"<p class='warn'>{w}</p>"
                   for w in wilcoxon_warnings(wilcoxon_floor(g)).values())
    return f"<div class='summary'><p>{' '.join(parts)}</p><ul>{''.join(items)}</ul>{note}</div>"


def wilcoxon_warnings(floor: dict[str, Any]) -> dict[str, str]:
    """The sentences the report prints when the exact Wilcoxon test cannot reach α: for the
    peak tests (``peak``) and per frequency (``per_frequency``)."""
    n, alpha, m = floor["n_subjects"], floor["alpha"], floor["per_frequency_tests"]
    out = {}
    if not floor["peak_tests_can_reach_alpha"]:
        out["peak"] = (
            f"With {n} subjects the exact two-tailed Wilcoxon test cannot give a P below "
            f"2/2<sup>{n}</sup> = {sig(floor['min_attainable_p'], 3)}, so its peak tests "
            f"cannot reach P &lt; {alpha:g} whatever the data.")
    if m and not floor["per_frequency_can_reach_alpha"]:
        out["per_frequency"] = (
            f"Per frequency, Holm-corrected over {m} frequencies, the smallest P the exact "
            f"Wilcoxon test can give with {n} subjects is {m} × 2/2<sup>{n}</sup> = "
            f"{sig(floor['per_frequency_min_attainable_p_holm'], 3)} ≥ {alpha:g}: no single "
            "frequency can differ from a0 by that test with this cohort, whatever the data. "
            "The per-frequency marks come from the paired t-test.")
    return out


def write_group_report(g: GroupAnalysis, out_dir: str | Path,
                       session_links: dict[str, str] | None = None) -> GroupReport:
    """Write subject_peaks.csv, group_stats.json, figures and group_report.html."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "subject_peaks.csv", out / "group_stats.json", out / "per_frequency.csv"]
    g.subject_peaks.to_csv(files[0], index=False)
    floor = wilcoxon_floor(g)
    stats_json = jsonable({
        "protocol": g.protocol, "subjects": list(g.subjects), "warnings": g.warnings,
        "tests": g.tests.to_dict(orient="records"),
        "per_frequency": g.per_frequency.to_dict(orient="records"),
        "pearson": g.pearson, "model": g.model.to_dict(orient="records"), "fit": g.fit,
        "wilcoxon_floor": floor, "exposure": exposure_table(g).to_dict(orient="records"),
        "conventions": {
            "head": "mean of the forehead's and the back of the head's STHT, every estimator",
            "effect_sizes": "cohen_dz and rank_biserial are of posture - a0 (a reduction is "
                            "negative); reduction_pct is 100*(a0 - posture)/a0",
            "tests.mean_peak": "mean of the subjects' peaks",
            "model.measured_peak": "peak of the cohort-mean curve"}})
    files[1].write_text(json.dumps(stats_json, indent=2))
    g.per_frequency.to_csv(files[2], index=False)
    figs = {"fig_group_curves": fig_group_curves(g), "fig_reductions": fig_reductions(g)}
    for stem, rendered in figs.items():
        files += rendered.write(out, stem)
    table = summary_table(g)
    fig = Figures()
    links = "".join(f"<li><a href='{html.escape(h)}'>{html.escape(s)}</a></li>"
                    for s, h in (session_links or {}).items())
    subj = ", ".join(f"{s} ({len(an.usable())} trials)" for s, an in g.subjects.items())
    head_tests = g.tests[g.tests.location == "head"]
    floor_notes = wilcoxon_warnings(floor)
    fit_html = ""
    if g.fit:
        fp = fit_table(g.fit)
        fit_html = (f"<p>Fitted to the cohort-mean a0 lock-in curve (R² = "
                    f"{sig(g.fit.get('r_squared'), 3)}"
                    f"{'' if g.fit.get('success') else ', the fit did not converge'}); the "
                    "other parameters keep their nominal values.</p>" + table_html(fp)
                    + f"<p class='note'>Determined by the data: {DETERMINED_RULE}. A "
                      "parameter that fails it is not determined by these data: other values "
                      "(or other values of the parameter it correlates with) fit the curve as "
                      "well. Standard errors and correlations from the Jacobian at the "
                      "solution.</p>" + _fit_verdict(fp))
    sections = [
        ("Summary", _plain_summary(g)),
        ("Cohort", f"<p>Subjects: {html.escape(subj)}. Protocol <b>"
                   f"{html.escape(g.protocol or '?')}</b>.</p>"
         + "".join(f"<p class='warn'>Warning: {html.escape(w)}</p>" for w in g.warnings)
         + (f"<p>Session reports:</p><ul>{links}</ul>" if links else "")),
        ("Methods",
         "<p>Head STHT is the study's: the mean of the forehead's and the back of the head's "
         "STHT, for every estimator. Each subject's peak is the maximum of that subject's "
         "mean curve (repeats averaged) over the tested frequencies, per estimator and "
         "location. Two peaks appear in this report and each table names which: the <b>mean "
         "of the subjects' peaks</b> (and of their reductions; the paired tests, the summary, "
         "the comparison with the published study) and the <b>peak of the cohort-mean "
         "curve</b> (the model comparison, as the model is one curve). Each supported "
         "posture's peak is compared with a0 across subjects by the Wilcoxon matched-pairs "
         "signed-rank test (two-tailed, exact) and the paired t-test (scipy.stats); effect "
         "sizes are Cohen's d<sub>z</sub> (mean paired difference / its SD) and the "
         "matched-pairs rank-biserial r, both of the difference posture − a0, so a reduction "
         "gives a negative effect size while the reduction 100·(a0 − posture)/a0 is "
         "positive; the mean reduction has a 95 % t confidence interval. Pearson r is "
         "computed between cohort-mean posture curves over frequency; per-frequency paired t "
         "and Wilcoxon tests vs a0 are Holm-corrected over the frequencies of each posture. "
         "With n subjects the exact Wilcoxon test cannot give a two-sided P below "
         "2/2<sup>n</sup> (m times that after Holm over m tests): the tables give that "
         "floor. * P &lt; 0.05, ** P &lt; 0.01.</p>"),
        ("Peak head STHT per posture",
         table_html(_peaks_table(g))
         + "<p class='note'>Mean ± SD of the subjects' peaks [95 % CI of the mean]. 'At the band "
           "edge': that many subjects' peaks lie at the lowest or highest tested frequency, "
           "so their resonance may lie outside the band and the 'peak' is the largest value "
           "measured, not a resonance.</p>"),
        ("Paired tests vs a0 (head)",
         table_html(_tests_table(head_tests).drop(columns="location"))
         + "<p class='note'>Cohen's d<sub>z</sub> and the rank-biserial r are of the paired "
           "difference posture − a0: negative when the posture lowers the peak, while the "
           "reduction 100·(a0 − posture)/a0 is then positive. 'Smallest P attainable': "
           "2/2<sup>n</sup>, the floor of the exact two-sided Wilcoxon test with n non-zero "
           "differences.</p>"
         + (f"<p class='warn'>{floor_notes['peak']}</p>" if "peak" in floor_notes else "")
         + fig(figs["fig_reductions"],
               "Mean of the subjects' peak reductions of head STHT vs a0, error bars the 95 % "
               "confidence interval of the mean (t distribution). Solid bars: lock-in; hatched: "
               "the study's ratio of maxima. Markers: the model's reduction with nominal "
               "parameters (—) and with parameters fitted to the cohort (×).")),
        ("Mean curves",
         fig(figs["fig_group_curves"],
             f"Head STHT per posture, mean ± 1 SD across the {g.n_subjects} subjects "
             "(each subject's repeats averaged first). Left: lock-in; right: the study's ratio "
             "of maxima.")),
        ("Pearson correlation of posture curves (head)",
         "".join(f"<p><b>{EST_LABEL[e]}</b></p>" + table_html(_pearson_table(g.pearson[e]))
                 for e in SHOWN if e in g.pearson)
         + "<p class='note'>* P &lt; 0.05, ** P &lt; 0.01. Curves that all rise with "
           "frequency correlate whatever their level: see the per-frequency tests.</p>"),
        ("Per-frequency paired tests vs a0 (head, Holm-corrected)",
         "".join(f"<p><b>{EST_LABEL[e]}</b>: mean difference posture − a0 of head STHT</p>"
                 + table_html(_per_frequency_matrix(g.per_frequency, e))
                 for e in SHOWN)
         + "<p class='note'>Marks from the paired t-test, Holm-corrected over the frequencies "
           "of each posture: * P &lt; 0.05, ** P &lt; 0.01. Full table (with the Wilcoxon "
           "P, Holm-corrected, and its floor min_attainable_p_holm) in per_frequency.csv.</p>"
         + (f"<p class='warn'>{floor_notes['per_frequency']}</p>"
            if "per_frequency" in floor_notes else "")),
        ("Model comparison", table_html(_model_table(g.model))
         + "<p class='note'>Measured: the peak of the cohort-mean curve (each subject's "
           "repeats averaged, then the subjects), its frequency and its reduction vs the "
           "cohort-mean a0 curve's peak; the mean of the subjects' peaks is in the tables "
           "above. Model peaks are taken within the tested band, as the measured "
           "ones are: a model resonance at the band's edge means the model's own resonance "
           "lies at or beyond it. pp = percentage points (measured − model reduction).</p>"
         + fit_html),
        ("Exposure (seat, ISO 2631-1 Wk)", _exposure_html(g)),
        ("Beside the published study", _published_html(g)),
        ("All paired tests (every estimator and location)",
         details("Table (click to open)", table_html(_tests_table(g.tests)))),
    ]
    page = out / "group_report.html"
    page.write_text(html_page(f"Seat-to-head transmissibility: cohort of {g.n_subjects} "
                                 "subjects", sections))
    files.append(page)
    return GroupReport(out, page, files, table)
