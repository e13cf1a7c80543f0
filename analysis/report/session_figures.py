"""The figures of one session's report: STHT per location and per posture, beside the model,
the estimators' bias, and the seat's exposure over the session.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from analysis.model_curves import ModelCurves, model_curves
from analysis.report.figures import (
    LOC_STYLE,
    POSTURE_COLORS,
    XLABEL,
    Rendered,
    band,
    grid,
    limit_lines,
    render,
    suptitle,
)
from analysis.report.format import (
    EST_LABEL,
    LOC_LABEL,
    posture_label,
)
from analysis.trials import LOCATIONS, SessionAnalysis, exposure_frame
from daq.dsp.iso2631 import VDV_ACTION, VDV_LIMIT

#: The report's figures, in the order their files are written.
FIGURES = ("fig_locations", "fig_postures", "fig_model", "fig_peak_ratio_bias", "fig_exposure")
#: The figures a helper process renders (the rest, and the tables, in the report's process):
#: about half of the rendering time.
HELPER_FIGURES = ("fig_locations", "fig_model")


def curve_of(df: pd.DataFrame, post: str, est: str, loc: str) -> pd.DataFrame:
    sel = df[(df.posture == post) & (df.estimator == est) & (df.location == loc)]
    return sel.sort_values("frequency_hz")


def fig_locations(an: SessionAnalysis, curves: pd.DataFrame) -> Rendered:
    """Forehead, back of head and head (lock-in, mean ± SD of repeats) per posture."""
    posts = an.postures()
    fig, axes = grid(len(posts))
    for ax, post in zip(axes, posts, strict=False):
        color = POSTURE_COLORS.get(post, "tab:gray")
        for loc in LOCATIONS:
            c = curve_of(curves, post, "lockin", loc)
            ls, marker = LOC_STYLE[loc]
            ax.errorbar(c.frequency_hz, c.stht_mean, c.stht_sd, color=color, ls=ls,
                        marker=marker, ms=3.5, lw=1.2, capsize=2,
                        label=f"{LOC_LABEL[loc]}, lock-in")
        c = curve_of(curves, post, "peak_ratio", "head")
        ax.plot(c.frequency_hz, c.stht_mean, color="0.55", ls="-.", lw=1,
                label=f"{LOC_LABEL['head']}, study ratio of maxima")
        ax.set_title(posture_label(post), color=color)
        band(ax)
        ax.label_outer()
    # one key to the line styles, under the panels (inside one, it covered the curves)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=6.5)
    suptitle(fig, f"Subject {an.subject}: seat-to-head transmissibility at forehead, "
                   "back of head and their mean")
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return render(fig)


def fig_postures(an: SessionAnalysis, curves: pd.DataFrame) -> Rendered:
    """Mean head curves of all postures, lock-in and the study's ratio of maxima side by side."""
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 3.4), sharey=True)
    for ax, est in zip(axes, ("lockin", "peak_ratio"), strict=True):
        posts = an.postures()
        for k, post in enumerate(posts):
            c = curve_of(curves, post, est, "head")
            # a small horizontal dodge keeps the error bars of the postures apart
            dx = 0.04 * (k - (len(posts) - 1) / 2)
            ax.errorbar(c.frequency_hz + dx, c.stht_mean, c.stht_sd, marker="o", ms=3, capsize=2,
                        color=POSTURE_COLORS.get(post), label=posture_label(post))
        ax.set_title(f"estimator: {EST_LABEL[est]}")
        band(ax)
    axes[1].set_ylabel("")
    axes[0].legend(fontsize=7)
    suptitle(fig, f"Subject {an.subject}: head STHT (mean of forehead and back of head "
                   "STHT) per posture")
    fig.tight_layout()
    return render(fig)


def fig_model(an: SessionAnalysis, curves: pd.DataFrame, mc: ModelCurves) -> Rendered:
    """Measured head STHT (lock-in and study) beside the model's curves, per posture."""
    posts = an.postures()
    fig, axes = grid(len(posts))
    for ax, post in zip(axes, posts, strict=False):
        color = POSTURE_COLORS.get(post, "tab:gray")
        for label, per in mc.curves.items():
            true = "true" in label
            ax.plot(mc.freqs_hz, per[post], color=color if true else "0.6",
                    ls=":" if true else "-", lw=1.4, label=label)
        c = curve_of(curves, post, "lockin", "head")
        ax.errorbar(c.frequency_hz, c.stht_mean, c.stht_sd, color=color, marker="o", ms=3.5,
                    ls="none", capsize=2, label="measured, lock-in")
        c = curve_of(curves, post, "peak_ratio", "head")
        ax.plot(c.frequency_hz, c.stht_mean, color=color, marker="x", ms=4, ls="none",
                label="measured, study ratio of maxima")
        ax.set_title(posture_label(post), color=color)
        band(ax)
        ax.label_outer()
    axes[0].legend(fontsize=6.5, loc="lower right")
    suptitle(fig, f"Subject {an.subject}: measured head STHT vs the 4-DOF model")
    fig.tight_layout()
    return render(fig)


def fig_bias(bias: pd.DataFrame) -> Rendered:
    """The study's ratio-of-maxima bias relative to lock-in, per frequency and location."""
    fig, ax = plt.subplots(figsize=(5.2, 3.1))
    shades = {"forehead": "0.55", "backhead": "0.3", "head": "black"}
    for loc in LOCATIONS:
        b = bias[bias.location == loc].sort_values("frequency_hz")
        ls, marker = LOC_STYLE[loc]
        ax.errorbar(b.frequency_hz, 100 * b.bias_mean, 100 * b.bias_sd.fillna(0),
                    color=shades[loc], ls=ls, marker=marker, ms=3.5, capsize=2,
                    label=LOC_LABEL[loc])
    ax.axhline(0, color="0.4", lw=0.8)
    ax.set_xlabel(XLABEL)
    ax.set_ylabel("ratio of maxima / lock-in − 1 (%)")
    ax.set_title("Bias of the study's STHT estimator (ratio of maxima) vs lock-in",
                 fontsize=9.5, fontweight="bold")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return render(fig)


def fig_exposure(an: SessionAnalysis, exp: pd.DataFrame) -> Rendered:
    """The seat's cumulative VDV over the session (whole record, and the live guard's readings)
    with the holds shaded, and each attempt's VDV, against the EU values."""
    ex = an.exposure
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7.6, 5.4),
                                      gridspec_kw={"height_ratios": [1.2, 1.0]})
    if ex is not None and ex.curve_t_s.size:
        minutes = ex.curve_t_s / 60.0
        top.plot(minutes, ex.curve_vdv, color="black", lw=1.5,
                 label="whole seat record (analysis)")
        if ex.guard_t_s.size:
            top.plot(ex.guard_t_s / 60.0, ex.guard_vdv, color="tab:cyan", lw=1, ls=":",
                     label="live guard's readings" + (" (with the dose carried over)"
                                                     if ex.carried > 0 else ""))
        ymax = max(float(np.nanmax(ex.curve_vdv)), 1.0)
        # one collection per kind of hold (a 3 h session has over a hundred)
        spans: dict[str, list[tuple[float, float]]] = {}
        for a in ex.attempts:
            if math.isfinite(a.hold_start_s):
                key = a.posture if a.status == "completed" else ""
                spans.setdefault(key, []).append(
                    (a.hold_start_s / 60.0, (a.hold_end_s - a.hold_start_s) / 60.0))
        for key, bars in spans.items():
            if key:
                top.broken_barh(bars, (0, 3 * ymax), lw=0, alpha=0.18,
                                color=POSTURE_COLORS.get(key, "tab:gray"))
            else:
                top.broken_barh(bars, (0, 3 * ymax), lw=0, facecolor="none", hatch="////",
                                edgecolor="0.35", label="hold not completed")
        limit_lines(top, ymax)
        top.set_ylim(0, 1.08 * max([ymax, *(v for v in (VDV_ACTION, VDV_LIMIT)
                                            if v < 2.5 * ymax)]))
        top.set_xlim(0, float(minutes[-1]))
    top.set_xlabel("Session time (min, from the seat record's first sample)")
    top.set_ylabel("Cumulative VDV (m/s$^{1.75}$)")
    top.set_title(f"Subject {an.subject}: vibration dose at the seat (ISO 2631-1 Wk), "
                  "shaded: holds", fontsize=9.5, fontweight="bold")
    top.legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    x = np.arange(1, len(exp) + 1)
    colors = [POSTURE_COLORS.get(p, "tab:gray") for p in exp.posture]
    done = (exp.status == "completed").to_numpy()
    bottom.bar(x, exp.vdv_attempt, color=colors, alpha=0.3, width=0.85,
               label="light: prompt to end (lock, settle, hold)")
    bottom.bar(x, exp.vdv_hold.fillna(0.0), color=colors, alpha=0.85, width=0.55,
               hatch=[None if d else "///" for d in done], label="dark: hold")
    for post in an.postures():
        bottom.bar([0], [0], color=POSTURE_COLORS.get(post), label=posture_label(post))
    if (~done).any():
        bottom.bar([0], [0], color="white", edgecolor="0.3", hatch="///",
                   label="not completed")
    bottom.set_xlim(0.3, len(exp) + 0.7)
    bottom.set_xlabel("Trial attempt (recording order)")
    bottom.set_ylabel("VDV (m/s$^{1.75}$)")
    bottom.legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return render(fig)


def session_figures(names: Iterable[str], an: SessionAnalysis, curves: pd.DataFrame,
                    mc: ModelCurves, bias: pd.DataFrame, exp: pd.DataFrame
                    ) -> dict[str, Rendered]:
    """The figures ``names`` (of ``FIGURES``) rendered: the whole set, or a helper process's
    share of it (``analysis.split``)."""
    makers: dict[str, Callable[[], Rendered]] = {
        "fig_locations": lambda: fig_locations(an, curves),
        "fig_postures": lambda: fig_postures(an, curves),
        "fig_model": lambda: fig_model(an, curves, mc),
        "fig_peak_ratio_bias": lambda: fig_bias(bias),
        "fig_exposure": lambda: fig_exposure(an, exp)}
    return {name: makers[name]() for name in names}


def figure_inputs(an: SessionAnalysis) -> tuple[pd.DataFrame, ModelCurves, pd.DataFrame,
                                                pd.DataFrame]:
    """What the figures are drawn from: the curves, the model's curves over their band, the
    study estimator's bias and the exposure per attempt."""
    curves = an.curves()
    freqs = curves.frequency_hz.to_numpy()
    mc = model_curves(an, float(freqs.min()), float(freqs.max()))
    return curves, mc, an.peak_ratio_bias(), exposure_frame(an)


def helper_share(an: SessionAnalysis) -> dict[str, Rendered]:
    """``HELPER_FIGURES`` of ``an``, rendered (a helper process's job)."""
    return session_figures(HELPER_FIGURES, an, *figure_inputs(an))
