"""Outputs of one session's analysis: CSV tables, summary.json, figures and a self-contained HTML.

Figures are drawn with matplotlib's Agg backend and embedded into the HTML as base64 PNGs, so
the report is one file a researcher can send to a colleague.
"""

from __future__ import annotations

import base64
import html
import io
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

from analysis.iso2631 import VDV_ACTION, VDV_LIMIT, vdv_total
from analysis.trials import LOCATIONS, SessionAnalysis

LOC_STYLE = {"forehead": ("tab:red", "o"), "backhead": ("tab:blue", "s"),
             "head": ("black", "D")}
POSTURE_COLORS = {"a0": "black", "a1": "tab:red", "a2": "tab:blue", "a3": "tab:green",
                  "a4": "tab:purple", "a5": "tab:orange", "a6": "tab:brown", "a7": "tab:gray"}

plt.rcParams.update({"figure.dpi": 110, "savefig.dpi": 150, "font.size": 9,
                     "axes.grid": True, "grid.alpha": 0.3, "axes.spines.top": False,
                     "axes.spines.right": False, "legend.frameon": False})


@dataclass
class ModelCurves:
    """Model |STHT| curves (nominal, and the simulated subject's true parameters if known)."""

    freqs_hz: np.ndarray
    curves: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  #: label→posture→|H|

    def at(self, label: str, posture: str, f_hz: np.ndarray) -> np.ndarray:
        """The curve ``label`` of ``posture`` interpolated at ``f_hz``."""
        out: np.ndarray = np.interp(f_hz, self.freqs_hz, self.curves[label][posture])
        return out


def subject_params(metadata: dict[str, dict[str, str]]) -> Any:
    """The true model parameters of a simulated subject from the ``simulation`` record, or None."""
    from analysis.model.params import PARAM_NAMES, nominal_parameters

    sim = metadata.get("simulation", {})
    vals = {}
    for k, v in sim.items():
        name = k.split(".")[-1]
        if name in PARAM_NAMES:
            try:
                vals[name] = float(v)
            except ValueError:
                continue
    return nominal_parameters().replace(**vals) if vals else None


def model_curves(an: SessionAnalysis, f_lo: float, f_hi: float) -> ModelCurves:
    """Model curves over ``f_lo..f_hi`` Hz for the session's postures."""
    from analysis.model.params import nominal_parameters
    from analysis.model.response import stht

    f = np.linspace(f_lo, f_hi, 401)
    mc = ModelCurves(f)
    sets = {"model (nominal)": nominal_parameters()}
    truth = subject_params(an.metadata)
    if truth is not None:
        sets["model (subject, true)"] = truth
    for label, p in sets.items():
        mc.curves[label] = {post: np.abs(stht(p, post, f)) for post in an.postures()}
    return mc


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _grid(n: int) -> tuple[Any, list[Any]]:
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.7 * rows), sharex=True,
                             sharey=True, squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, list(axes.flat)


def _curve(df: pd.DataFrame, post: str, est: str, loc: str) -> pd.DataFrame:
    sel = df[(df.posture == post) & (df.estimator == est) & (df.location == loc)]
    return sel.sort_values("frequency_hz")


def fig_locations(an: SessionAnalysis, curves: pd.DataFrame) -> bytes:
    """Forehead, back of head and head (lock-in, mean ± SD of repeats) per posture."""
    posts = an.postures()
    fig, axes = _grid(len(posts))
    for ax, post in zip(axes, posts, strict=False):
        for loc in LOCATIONS:
            c = _curve(curves, post, "lockin", loc)
            color, marker = LOC_STYLE[loc]
            ax.errorbar(c.frequency_hz, c.stht_mean, c.stht_sd, color=color, marker=marker,
                        ms=3.5, lw=1.2, capsize=2, label=loc)
        c = _curve(curves, post, "peak_ratio", "head")
        ax.plot(c.frequency_hz, c.stht_mean, color="0.5", ls="--", lw=1, label="head, peak ratio")
        ax.set_title(f"{post}")
    for ax in list(axes)[: len(posts)]:
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel("STHT")
        ax.label_outer()
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Subject {an.subject}: seat-to-head transmissibility by location (lock-in)")
    fig.tight_layout()
    return _png(fig)


def fig_postures(an: SessionAnalysis, curves: pd.DataFrame) -> bytes:
    """Mean head curves of all postures, lock-in and the study's peak ratio side by side."""
    fig, axes = plt.subplots(1, 2, figsize=(7.6, 3.0), sharey=True)
    for ax, est in zip(axes, ("lockin", "peak_ratio"), strict=True):
        for post in an.postures():
            c = _curve(curves, post, est, "head")
            ax.errorbar(c.frequency_hz, c.stht_mean, c.stht_sd, marker="o", ms=3, capsize=2,
                        color=POSTURE_COLORS.get(post), label=post)
        ax.set_title({"lockin": "lock-in", "peak_ratio": "peak ratio (study)"}[est])
        ax.set_xlabel("frequency (Hz)")
    axes[0].set_ylabel("head STHT")
    axes[0].legend()
    fig.tight_layout()
    return _png(fig)


def fig_model(an: SessionAnalysis, curves: pd.DataFrame, mc: ModelCurves) -> bytes:
    """Measured head STHT (lock-in) beside the model's curves, per posture."""
    posts = an.postures()
    fig, axes = _grid(len(posts))
    styles = {"model (nominal)": ("tab:gray", "-"), "model (subject, true)": ("tab:green", ":")}
    for ax, post in zip(axes, posts, strict=False):
        for label, per in mc.curves.items():
            color, ls = styles.get(label, ("tab:gray", "-."))
            ax.plot(mc.freqs_hz, per[post], color=color, ls=ls, lw=1.4, label=label)
        c = _curve(curves, post, "lockin", "head")
        ax.errorbar(c.frequency_hz, c.stht_mean, c.stht_sd, color="black", marker="o", ms=3.5,
                    ls="none", capsize=2, label="measured (lock-in)")
        c = _curve(curves, post, "peak_ratio", "head")
        ax.plot(c.frequency_hz, c.stht_mean, color="tab:red", marker="x", ms=4, ls="none",
                label="measured (peak ratio)")
        ax.set_title(post)
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel("head STHT")
        ax.label_outer()
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return _png(fig)


def fig_bias(bias: pd.DataFrame) -> bytes:
    """The study's peak-ratio bias relative to lock-in, per frequency and location."""
    fig, ax = plt.subplots(figsize=(4.6, 2.8))
    for loc in LOCATIONS:
        b = bias[bias.location == loc].sort_values("frequency_hz")
        color, marker = LOC_STYLE[loc]
        ax.errorbar(b.frequency_hz, 100 * b.bias_mean, 100 * b.bias_sd.fillna(0), color=color,
                    marker=marker, ms=3.5, capsize=2, label=loc)
    ax.axhline(0, color="0.4", lw=0.8)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("peak ratio / lock-in − 1 (%)")
    ax.set_title("Bias of the study's ratio of maxima")
    ax.legend()
    fig.tight_layout()
    return _png(fig)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def summary_of(an: SessionAnalysis, curves: pd.DataFrame, peaks: pd.DataFrame,
               bias: pd.DataFrame, mc: ModelCurves) -> dict[str, Any]:
    """The content of ``summary.json``."""
    tr = an.trials
    status: dict[str, int] = {}
    for r in tr:
        status[r.status] = status.get(r.status, 0) + 1
    flags: dict[str, int] = {}
    for r in tr:
        for f in r.flags:
            flags[f] = flags.get(f, 0) + 1
    fb = []
    for post in an.postures():
        for est in ("peak_ratio", "lockin", "h1"):
            fo = _curve(curves, post, est, "forehead").set_index("frequency_hz").stht_mean
            ba = _curve(curves, post, est, "backhead").set_index("frequency_hz").stht_mean
            d = (fo - ba).dropna()
            if len(d):
                fb.append({"posture": post, "estimator": est, "mean_difference": float(d.mean()),
                           "max_difference": float(d.max()),
                           "at_frequency_hz": float(d.idxmax())})  # type: ignore[arg-type]
    model_rows = []
    for label, per in mc.curves.items():
        for post, h in per.items():
            i = int(np.argmax(h))
            model_rows.append({"model": label, "posture": post, "peak": float(h[i]),
                               "resonance_hz": float(mc.freqs_hz[i])})
    vdvs = [r.seat_vdv for r in an.usable() if math.isfinite(r.seat_vdv)]
    total = vdv_total(vdvs) if vdvs else float("nan")
    out: dict[str, Any] = _jsonable({
        "sources": an.sources, "subject": an.subject, "protocol": an.protocol,
        "truncated": an.truncated, "warnings": an.warnings,
        "trials": {"total": len(tr), "by_status": status, "usable": len(an.usable()),
                   "flags": flags},
        "postures": an.postures(),
        "peaks": peaks.to_dict(orient="records"),
        "forehead_minus_backhead": fb,
        "peak_ratio_bias": bias.to_dict(orient="records"),
        "model": model_rows,
        "exposure": {"seat_vdv_total": total, "vdv_action": VDV_ACTION, "vdv_limit": VDV_LIMIT,
                     "note": "VDV over the analysed steady windows only"},
    })
    return out


def summary_table(peaks: pd.DataFrame) -> pd.DataFrame:
    """The short printed table: head peak per posture by estimator, resonance and reduction."""
    p = peaks[peaks.location == "head"].set_index(["posture", "estimator"])
    rows = []
    for post in sorted(set(peaks.posture)):
        def get(est: str, col: str, post: str = post) -> float:
            return float(p.loc[(post, est), col]) if (post, est) in p.index else float("nan")  # type: ignore[arg-type]
        rows.append({"posture": post, "study": get("peak_ratio", "peak"),
                     "lockin": get("lockin", "peak"), "h1": get("h1", "peak"),
                     "f_hz": get("lockin", "resonance_hz"),
                     "red_study%": get("peak_ratio", "reduction_vs_a0_pct"),
                     "red_lockin%": get("lockin", "reduction_vs_a0_pct")})
    return pd.DataFrame(rows)


def _table_html(df: pd.DataFrame, fmt: str = "{:.3f}") -> str:
    return df.to_html(index=False, float_format=lambda v: fmt.format(v), na_rep="–",
                      border=0, classes="t")


CSS = """body{font-family:system-ui,sans-serif;max-width:980px;margin:2em auto;color:#222}
h1{font-size:1.5em}h2{font-size:1.15em;border-bottom:1px solid #ccc;margin-top:1.6em}
table.t{border-collapse:collapse;font-size:.82em;margin:.5em 0}
table.t td,table.t th{padding:2px 8px;border-bottom:1px solid #eee;text-align:right}
img{max-width:100%}.warn{color:#a40}.note{color:#555;font-size:.9em}"""


def html_page(title: str, sections: list[tuple[str, str]]) -> str:
    """A self-contained HTML page from ``(heading, html body)`` sections."""
    body = "".join(f"<h2>{html.escape(h)}</h2>\n{b}\n" for h, b in sections)
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
            f"</title><style>{CSS}</style></head><body><h1>{html.escape(title)}</h1>\n{body}"
            "</body></html>\n")


def img(png: bytes, alt: str) -> str:
    """An ``<img>`` with the PNG embedded as base64."""
    return (f"<img alt='{html.escape(alt)}' "
            f"src='data:image/png;base64,{base64.b64encode(png).decode()}'>")


@dataclass
class SessionReport:
    """Paths of what ``write_session_report`` produced, and the printed table."""

    out_dir: Path
    html: Path
    files: list[Path]
    table: pd.DataFrame
    summary: dict[str, Any]


def write_session_report(an: SessionAnalysis, out_dir: str | Path) -> SessionReport:
    """Write trials.csv, curves.csv, summary.json, the figures and report.html into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    trials = an.trials_frame()
    curves = an.curves()
    peaks = an.peaks()
    bias = an.peak_ratio_bias()
    freqs = curves.frequency_hz.to_numpy()
    mc = model_curves(an, float(freqs.min()), float(freqs.max()))
    summary = summary_of(an, curves, peaks, bias, mc)
    files = [out / "trials.csv", out / "curves.csv", out / "summary.json"]
    trials.to_csv(files[0], index=False)
    curves[curves.estimator.isin(["peak_ratio", "lockin", "h1"])].to_csv(files[1], index=False)
    files[2].write_text(json.dumps(summary, indent=2))
    figs = {"fig_locations.png": fig_locations(an, curves),
            "fig_postures.png": fig_postures(an, curves),
            "fig_model.png": fig_model(an, curves, mc),
            "fig_peak_ratio_bias.png": fig_bias(bias)}
    for name, png in figs.items():
        (out / name).write_bytes(png)
        files.append(out / name)
    table = summary_table(peaks)

    warn = "".join(f"<p class='warn'>{html.escape(w)}</p>" for w in an.warnings)
    flagged = trials[(trials["flags"] != "") | (trials["status"] != "completed")]
    cols = [c for c in ("trial_id", "posture", "frequency_hz", "repeat", "status", "reason",
                        "f_plate_hz", "flags") if c in trials.columns]
    fb = pd.DataFrame(summary["forehead_minus_backhead"])
    bias_head = bias[bias.location == "head"]
    exp = summary["exposure"]
    sections = [
        ("Session", f"<p>Subject <b>{html.escape(an.subject)}</b>, protocol "
                    f"<b>{html.escape(an.protocol or '?')}</b>; "
                    f"{summary['trials']['usable']} usable of {len(an.trials)} trials. "
                    f"Sources: {html.escape(', '.join(an.sources))}.</p>{warn}"),
        ("Head peaks per posture", _table_html(table)
         + "<p class='note'>peak_ratio is the study's ratio of maxima; lockin and h1 are "
           "unbiased estimators at the measured drive frequency. Reduction is vs a0, in %."
           "</p>"),
        ("Curves by location", img(figs["fig_locations.png"], "locations")),
        ("Postures", img(figs["fig_postures.png"], "postures")),
        ("Measured vs model", img(figs["fig_model.png"], "model")
         + _table_html(pd.DataFrame(summary["model"]))),
        ("Bias of the study's peak ratio", img(figs["fig_peak_ratio_bias.png"], "bias")
         + _table_html(bias_head, "{:.4f}")),
        ("Forehead − back of head", _table_html(fb) if len(fb) else "<p>–</p>"),
        ("Exposure (seat, ISO 2631-1 Wk)",
         f"<p>Total VDV over the analysed windows: {exp['seat_vdv_total'] or float('nan'):.2f}"
         f" m/s<sup>1.75</sup> (action value {VDV_ACTION}, limit {VDV_LIMIT}).</p>"),
        ("Peaks, all estimators and locations", _table_html(peaks)),
        ("Trials not completed or flagged",
         _table_html(flagged[cols]) if len(flagged) else "<p>None.</p>"),
    ]
    page = out / "report.html"
    page.write_text(html_page(f"STHT session report: {an.subject}", sections))
    files.append(page)
    return SessionReport(out, page, files, table, summary)
