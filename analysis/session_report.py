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

from analysis.trials import LOCATIONS, SessionAnalysis
from daq.dsp.iso2631 import VDV_ACTION, VDV_LIMIT, vdv_total

#: One colour per posture, the same in every figure of the session and group reports.
POSTURE_COLORS = {"a0": "black", "a1": "tab:red", "a2": "tab:blue", "a3": "tab:green",
                  "a4": "tab:purple", "a5": "tab:orange", "a6": "tab:brown", "a7": "tab:gray"}
#: Line style and marker per head location (the colour is the posture's).
LOC_STYLE = {"forehead": ("--", "^"), "backhead": (":", "s"), "head": ("-", "o")}
LOC_LABEL = {"forehead": "forehead", "backhead": "back of head",
             "head": "head (mean of the two STHTs)"}
EST_LABEL = {"peak_ratio": "study (ratio of maxima)", "lockin": "lock-in", "h1": "H1"}
EST_COLORS = {"peak_ratio": "tab:orange", "lockin": "black", "h1": "tab:cyan"}
YLABEL = "STHT |head/seat| (-)"
XLABEL = "Frequency (Hz)"

FLAG_TEXT = {
    "frequency_off": "the drive frequency measured on the plate differs from the scheduled "
                     "one by more than 0.05 Hz or 2 %",
    "low_coherence": "coherence of the forehead or the back of the head with the seat at the "
                     "drive frequency below 0.9 (H1 estimate unreliable: noise or non-linear "
                     "response)",
    "saturation": "a sample reached the ±16 g full scale (trial excluded)",
    "drops": "gaps in a sensor's samples inside the steady window",
    "movement_artefact": "a burst in a head sensor's signal not explained by the drive and "
                         "its harmonics (the subject moved; the study's ratio of maxima is "
                         "most affected)",
    "seat_not_following": "seat and plate differ by more than 10 % in amplitude or 0.2 rad "
                          "in phase at the drive (the seat is meant to be rigid)",
    "missing_sensor": "a required sensor delivered no data in the window (trial excluded)",
    "too_short": "fewer than 3 whole drive cycles in the steady window (trial excluded)",
}

plt.rcParams.update({"figure.dpi": 110, "savefig.dpi": 150, "font.size": 9,
                     "axes.grid": True, "grid.alpha": 0.3, "axes.spines.top": False,
                     "axes.spines.right": False, "legend.frameon": False})


def posture_label(post: str) -> str:
    """``"a1 head"``: the posture's name with its description from the model."""
    from analysis.model import POSTURES

    p = POSTURES.get(post)
    return f"{post} {p.label}" if p is not None else post


def _number(v: Any) -> float | str:
    """``v`` as a finite float, or the text a table shows instead (``–`` for missing values)."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    return x if math.isfinite(x) else "–"


def sig(v: Any, digits: int = 4) -> str:
    """``v`` to ``digits`` significant figures (``–`` for missing values)."""
    x = _number(v)
    if isinstance(x, str):
        return x
    if x == 0:
        return "0"
    out = f"{x:#.{digits}g}"  # '#' keeps trailing zeros: a column reads 1.200, 1.369
    if "e" in out and abs(x) >= 1:  # 51780, not 5.178e+04
        return f"{round(x, digits - 1 - math.floor(math.log10(abs(x)))):.0f}"
    if "e" in out:
        return f"{x:.{digits - 1}e}"
    return out.rstrip(".")


def fixed(v: Any, decimals: int = 1) -> str:
    """``v`` with ``decimals`` decimals (``–`` for missing values)."""
    x = _number(v)
    if isinstance(x, str):
        return x
    out = f"{x:.{decimals}f}"
    return out[1:] if out.startswith("-") and float(out) == 0 else out  # no "-0.0"


def p_eq(p: Any) -> str:
    """``"= 0.0312"`` or ``"< 0.001"``, to follow a P in running text."""
    s = pval(p)
    return s if s.startswith("<") else f"= {s}"


def pval(p: Any) -> str:
    """A P value as a paper prints it: 3 significant figures, ``< 0.001`` below."""
    try:
        x = float(p)
    except (TypeError, ValueError):
        return "–"
    if not math.isfinite(x):
        return "–"
    return "< 0.001" if x < 0.001 else f"{x:.3g}"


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


@dataclass(frozen=True)
class Rendered:
    """A figure as PNG (embedded in the report) and as PDF (vector, for a paper)."""

    png: bytes
    pdf: bytes

    def write(self, out: Path, stem: str) -> list[Path]:
        """``stem.png`` and ``stem.pdf`` in ``out``; returns their paths."""
        paths = [out / f"{stem}.png", out / f"{stem}.pdf"]
        paths[0].write_bytes(self.png)
        paths[1].write_bytes(self.pdf)
        return paths


def _render(fig: Any) -> Rendered:
    out = {}
    for fmt in ("png", "pdf"):
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, bbox_inches="tight")
        out[fmt] = buf.getvalue()
    plt.close(fig)
    return Rendered(**out)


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


def _suptitle(fig: Any, text: str) -> None:
    fig.suptitle(text, fontsize=10, fontweight="bold")


def _band(ax: Any) -> None:
    ax.set_xlabel(XLABEL)
    ax.set_ylabel(YLABEL)


def fig_locations(an: SessionAnalysis, curves: pd.DataFrame) -> Rendered:
    """Forehead, back of head and head (lock-in, mean ± SD of repeats) per posture."""
    posts = an.postures()
    fig, axes = _grid(len(posts))
    for ax, post in zip(axes, posts, strict=False):
        color = POSTURE_COLORS.get(post, "tab:gray")
        for loc in LOCATIONS:
            c = _curve(curves, post, "lockin", loc)
            ls, marker = LOC_STYLE[loc]
            ax.errorbar(c.frequency_hz, c.stht_mean, c.stht_sd, color=color, ls=ls,
                        marker=marker, ms=3.5, lw=1.2, capsize=2,
                        label=f"{LOC_LABEL[loc]}, lock-in")
        c = _curve(curves, post, "peak_ratio", "head")
        ax.plot(c.frequency_hz, c.stht_mean, color="0.55", ls="-.", lw=1,
                label=f"{LOC_LABEL['head']}, study ratio of maxima")
        ax.set_title(posture_label(post), color=color)
        _band(ax)
        ax.label_outer()
    axes[0].legend(fontsize=6.5, loc="best")
    _suptitle(fig, f"Subject {an.subject}: seat-to-head transmissibility at forehead, "
                   "back of head and their mean")
    fig.tight_layout()
    return _render(fig)


def fig_postures(an: SessionAnalysis, curves: pd.DataFrame) -> Rendered:
    """Mean head curves of all postures, lock-in and the study's ratio of maxima side by side."""
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 3.4), sharey=True)
    for ax, est in zip(axes, ("lockin", "peak_ratio"), strict=True):
        posts = an.postures()
        for k, post in enumerate(posts):
            c = _curve(curves, post, est, "head")
            # a small horizontal dodge keeps the error bars of the postures apart
            dx = 0.04 * (k - (len(posts) - 1) / 2)
            ax.errorbar(c.frequency_hz + dx, c.stht_mean, c.stht_sd, marker="o", ms=3, capsize=2,
                        color=POSTURE_COLORS.get(post), label=posture_label(post))
        ax.set_title(f"estimator: {EST_LABEL[est]}")
        _band(ax)
    axes[1].set_ylabel("")
    axes[0].legend(fontsize=7)
    _suptitle(fig, f"Subject {an.subject}: head STHT (mean of forehead and back of head "
                   "STHT) per posture")
    fig.tight_layout()
    return _render(fig)


def fig_model(an: SessionAnalysis, curves: pd.DataFrame, mc: ModelCurves) -> Rendered:
    """Measured head STHT (lock-in and study) beside the model's curves, per posture."""
    posts = an.postures()
    fig, axes = _grid(len(posts))
    for ax, post in zip(axes, posts, strict=False):
        color = POSTURE_COLORS.get(post, "tab:gray")
        for label, per in mc.curves.items():
            true = "true" in label
            ax.plot(mc.freqs_hz, per[post], color=color if true else "0.6",
                    ls=":" if true else "-", lw=1.4, label=label)
        c = _curve(curves, post, "lockin", "head")
        ax.errorbar(c.frequency_hz, c.stht_mean, c.stht_sd, color=color, marker="o", ms=3.5,
                    ls="none", capsize=2, label="measured, lock-in")
        c = _curve(curves, post, "peak_ratio", "head")
        ax.plot(c.frequency_hz, c.stht_mean, color=color, marker="x", ms=4, ls="none",
                label="measured, study ratio of maxima")
        ax.set_title(posture_label(post), color=color)
        _band(ax)
        ax.label_outer()
    axes[0].legend(fontsize=6.5, loc="lower right")
    _suptitle(fig, f"Subject {an.subject}: measured head STHT vs the 4-DOF model")
    fig.tight_layout()
    return _render(fig)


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
    return _render(fig)


def exposure_frame(an: SessionAnalysis) -> pd.DataFrame:
    """One row per trial attempt, in recording order: its status, the seat's VDV from prompt to
    trial end and over its hold (m/s^1.75, from the whole seat record), and for analysed trials
    the steady window's Wk r.m.s. (m/s²), VDV and crest factor (its steady state)."""
    ex = an.exposure
    steady = {r.trial_id: r for r in an.usable()}
    rows = []
    for a in ex.attempts if ex is not None else ():
        r = steady.get(a.trial_id) if a.status == "completed" else None
        rows.append({"trial_id": a.trial_id, "attempt": a.attempt, "posture": a.posture,
                     "frequency_hz": a.frequency_hz, "status": a.status,
                     "start_s": a.start_s, "hold_start_s": a.hold_start_s,
                     "hold_end_s": a.hold_end_s, "vdv_attempt": a.vdv_attempt,
                     "vdv_hold": a.vdv_hold,
                     "seat_aw_rms_m_s2": r.seat_aw_rms_m_s2 if r else float("nan"),
                     "seat_vdv": r.seat_vdv if r else float("nan"),
                     "seat_crest": r.seat_crest if r else float("nan")})
    return pd.DataFrame(rows, columns=["trial_id", "attempt", "posture", "frequency_hz",
                                       "status", "start_s", "hold_start_s", "hold_end_s",
                                       "vdv_attempt", "vdv_hold", "seat_aw_rms_m_s2",
                                       "seat_vdv", "seat_crest"])


def _limit_lines(ax: Any, ymax: float) -> None:
    for val, name, c in ((VDV_ACTION, "EU action value", "tab:orange"),
                         (VDV_LIMIT, "EU limit value", "tab:red")):
        if val < 2.5 * ymax:
            ax.axhline(val, color=c, ls="--", lw=1, label=f"{name} {val} m/s$^{{1.75}}$")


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
        _limit_lines(top, ymax)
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
    return _render(fig)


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
        "exposure": {**(an.exposure.as_dict() if an.exposure is not None else {}),
                     "steady_windows": total, "vdv_action": VDV_ACTION, "vdv_limit": VDV_LIMIT,
                     "note": "seat Wk VDV, m/s^1.75: total, holds and outside_holds from the "
                             "whole seat record (every second of it, in trials or not); guard: "
                             "the live guard's last reading; steady_windows: the analysed "
                             "trials' steady windows only"},
    })
    return out


def _true(v: Any) -> bool:
    """A flag column's value as a bool (missing is False)."""
    return isinstance(v, bool | np.bool_) and bool(v)


def summary_table(peaks: pd.DataFrame) -> pd.DataFrame:
    """The short printed table: head peak per posture by estimator, its frequency, reduction."""
    p = peaks[peaks.location == "head"].set_index(["posture", "estimator"])
    rows = []
    for post in sorted(set(peaks.posture)):
        def get(est: str, col: str, post: str = post) -> Any:
            return p.loc[(post, est), col] if (post, est) in p.index else float("nan")
        edge = _true(get("lockin", "at_band_edge"))
        rows.append({"posture": post, "study": get("peak_ratio", "peak"),
                     "lock-in": get("lockin", "peak"), "H1": get("h1", "peak"),
                     "f_peak Hz": f"{float(get('lockin', 'resonance_hz')):.1f}"
                                  + ("*" if edge else ""),
                     "red. study %": get("peak_ratio", "reduction_vs_a0_pct")
                     if post != "a0" else float("nan"),
                     "red. lock-in %": get("lockin", "reduction_vs_a0_pct")
                     if post != "a0" else float("nan")})
    return pd.DataFrame(rows)


def _cell(v: Any) -> str:
    if isinstance(v, bool | np.bool_):
        return "yes" if v else ""
    if isinstance(v, float | np.floating):
        return sig(v)
    return html.escape(str(v))


def _table_html(df: pd.DataFrame, fmt: str | None = None) -> str:
    """An HTML table; floats to 4 significant figures unless ``fmt`` is given."""
    if fmt is not None:
        df = df.map(lambda v: fmt.format(v) if isinstance(v, float) and math.isfinite(v)
                    else v)
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    body = "".join("<tr>" + "".join(f"<td>{_cell(v)}</td>" for v in row) + "</tr>"
                   for row in df.itertuples(index=False))
    return f"<table class='t'><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


CSS = """body{font-family:system-ui,sans-serif;max-width:1000px;margin:2em auto;color:#222;
line-height:1.4}h1{font-size:1.5em}h2{font-size:1.15em;border-bottom:1px solid #ccc;
margin-top:1.6em}table.t{border-collapse:collapse;font-size:.8em;margin:.5em 0}
table.t td,table.t th{padding:2px 7px;border-bottom:1px solid #eee;text-align:right;
vertical-align:top}table.t th{border-bottom:1px solid #999;background:#f6f6f6}
table.t td:first-child,table.t th:first-child{text-align:left}
figure{margin:1em 0}figcaption{font-size:.85em;color:#444;max-width:860px}
img{max-width:100%}.warn{color:#a40;font-weight:bold}.note{color:#555;font-size:.88em}
.summary{background:#f4f7fb;padding:.6em 1em;border-left:4px solid #48c}"""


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


class Figures:
    """Numbers the figures of a report and wraps each with its caption."""

    def __init__(self) -> None:
        self.n = 0

    def __call__(self, figure: Rendered, caption: str) -> str:
        """``<figure>`` with the embedded PNG and "Figure N. caption"."""
        self.n += 1
        return (f"<figure>{img(figure.png, caption)}<figcaption><b>Figure {self.n}.</b> {caption}"
                "</figcaption></figure>")


def details(summary: str, body: str) -> str:
    """A collapsed block (long tables)."""
    return f"<details><summary>{html.escape(summary)}</summary>{body}</details>"


def repeat_note(curves: pd.DataFrame) -> str:
    """How many repeats the error bars stand for."""
    n = curves["n"].astype(int) if len(curves) else pd.Series([0])
    lo, hi = int(n.min()), int(n.max())
    if hi <= 1:
        return "One repeat per posture and frequency, so no error bars."
    rng = f"{lo}" if lo == hi else f"{lo}–{hi}"
    return f"Error bars: ± 1 SD of the {rng} repeats per posture and frequency."


@dataclass
class SessionReport:
    """Paths of what ``write_session_report`` produced, and the printed table."""

    out_dir: Path
    html: Path
    files: list[Path]
    table: pd.DataFrame
    summary: dict[str, Any]


def _header(an: SessionAnalysis, n_usable: int) -> str:
    md = an.metadata
    ses, sw, pro = md.get("session", {}), md.get("software", {}), md.get("protocol", {})
    desc = ""
    text = pro.get("text", "")
    if text:
        import tomllib

        try:
            desc = str(tomllib.loads(text).get("protocol", {}).get("description", ""))
        except tomllib.TOMLDecodeError:
            desc = ""
    by_status: dict[str, int] = {}
    for r in an.trials:
        by_status[r.status] = by_status.get(r.status, 0) + 1
    sub = md.get("subject", {})
    facts = [f"{sub[k]} {unit}" for k, unit in (("age_years", "years"), ("mass_kg", "kg"),
                                                 ("height_m", "m")) if sub.get(k)]
    rows = [("Subject", an.subject + (f" ({', '.join(facts)})" if facts else "")),
            ("Protocol", (an.protocol or "?") + (f": {desc}" if desc else "")),
            ("Date (start)", ses.get("start_wall_time", "") or "not recorded"),
            ("Operator", ses.get("operator", "") or "not recorded"),
            ("Session id", ses.get("session_id", "") or "–"),
            ("Recorded with", f"{sw.get('name', '?')} {sw.get('version', '')}".strip()
             + (f", Python {sw['python']}" if sw.get("python") else "")),
            ("Trials", f"{n_usable} analysed of {len(an.trials)} ("
             + ", ".join(f"{v} {k}" for k, v in sorted(by_status.items())) + ")"),
            ("Source file(s)", ", ".join(an.sources))]
    if "simulation" in md:
        sim = md["simulation"]
        rows.append(("Simulated rig", f"yes (subject seed {sim.get('subject_seed', '?')}, "
                                      f"noise {sig(sim.get('noise_rms_g', 'nan'), 2)} g r.m.s.)"))
    check = md.get("rig_check")
    if check is not None:
        rows.append(("Rig check", _rig_check_line(check)))
    tab = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(str(v))}</td></tr>"
                  for k, v in rows)
    out = f"<table class='t'>{tab}</table>"
    if check is not None:
        out += "".join(f"<p class='warn'>Rig check: {html.escape(w)}</p>"
                       for w in filter(None, check.get("warnings", "").split(" | ")))
    if an.sensors:
        sens = pd.DataFrame([{"sensor": s["placement"],
                              "configured rate (Hz)": sig(s["configured_hz"]),
                              "delivered rate (Hz)": sig(s["delivered_hz"]),
                              "samples": str(s["samples"]), "lost samples": str(s["lost_samples"]),
                              "lost (%)": fixed(s["lost_pct"], 2)} for s in an.sensors])
        out += _table_html(sens)
    if an.truncated:
        out += ("<p class='warn'>Truncated recording: the session file ends abruptly (the "
                "recording was interrupted). Only the trials complete in it are analysed.</p>")
    out += "".join(f"<p class='warn'>Warning: {html.escape(w)}</p>" for w in an.warnings
                   if "truncated" not in w)
    return out


def _rig_check_line(check: dict[str, str]) -> str:
    """The session's rig check (``daq check``, stored by ``daq run --rig-check``) in a line."""
    if check.get("status") != "given":
        return "none given"
    steps = "; ".join(f"{k.removeprefix('step.')} {v.partition(':')[0]}"
                      for k, v in check.items() if k.startswith("step."))
    sim = " on the simulated rig" if check.get("simulated") == "true" else ""
    return (f"{check.get('verdict', '?').upper()}{sim}, made {check.get('made_at', '?')} "
            f"({steps})")


def _methods(an: SessionAnalysis, curves: pd.DataFrame) -> str:
    st = an.settings
    use = an.usable()
    wins = [r.window_s for r in use if math.isfinite(r.window_s)]
    fss = [r.fs_hz for r in use if math.isfinite(r.fs_hz)]
    hold = (f"{sig(st['hold_s'], 3)} s hold" if "hold_s" in st else "hold")
    settle = (f"the first {sig(st['settle_s'], 3)} s (settling of subject and plate) were "
              "dropped and " if "settle_s" in st else "")
    amp = f" of {sig(st['amplitude_mm'], 3)} mm amplitude" if "amplitude_mm" in st else ""
    win = (f" (median {sig(float(np.median(wins)), 3)} s, at {sig(float(np.median(fss)), 4)} "
           "Hz)" if wins and fss else "")
    plate = ("plate sensor" if any(math.isfinite(r.f_plate_hz) for r in use)
             else "seat sensor (no plate data)")
    return (
        f"<p>Each trial is a sinusoidal vertical displacement{amp} at a scheduled frequency. "
        f"Of every {hold}, {settle}the rest was trimmed to whole cycles of the drive "
        f"frequency measured on the {plate}{win}. The vertical acceleration of each sensor "
        "is its acceleration projected on its own gravity direction (the mean acceleration "
        "vector over the window), minus gravity, so it does not depend on how the patch was "
        "stuck on.</p>"
        "<p>Seat-to-head transmissibility (STHT) is estimated three ways: "
        "<b>study (ratio of maxima)</b>, the study's method, max |head| / max |seat|, kept for "
        "comparability; <b>lock-in</b>, the amplitude (and phase) of head and seat at the "
        "measured drive frequency by a least-squares sine fit, their ratio; <b>H1</b>, the "
        "cross-spectral estimate G<sub>sh</sub>/G<sub>ss</sub> at the drive frequency, with "
        "the coherence γ². Each estimator is applied to the forehead and to the back of the "
        "head; <b>head</b> is, as in the study, the mean of the two sensors' STHT (the mean of "
        "the two ratios, not the ratio of the averaged signals), for every estimator. "
        "Repeats are averaged per posture and frequency; the peak of each posture's curve "
        "and its frequency are reported, with a mark when the peak lies at the edge "
        "of the tested band (the true resonance may lie outside it). Reductions are "
        "100·(peak<sub>a0</sub> − peak)/peak<sub>a0</sub>. "
        f"{repeat_note(curves)}</p>"
        "<p>Exposure is the seat's vertical acceleration weighted by ISO 2631-1 "
        "W<sub>k</sub> (the standard's analogue response, applied in the frequency domain). "
        "Per trial: r.m.s., vibration dose value (VDV) and crest factor of the steady "
        "window's steady state (the window weighted as whole periods of the measured drive, "
        "so the weighting filter's start-up transient does not enter). Per session: the "
        "whole seat record weighted from its first sample, every second counted whatever "
        "the run was doing, split into the holds and the rest.</p>")


def _peaks_table(peaks: pd.DataFrame, mc: ModelCurves, label: str) -> pd.DataFrame:
    p = peaks[peaks.location == "head"].set_index(["posture", "estimator"])
    per = mc.curves[label]
    mpk = {post: float(np.max(h)) for post, h in per.items()}
    rows = []
    for post in sorted(set(peaks.posture)):
        def get(est: str, col: str, post: str = post) -> Any:
            return p.loc[(post, est), col] if (post, est) in p.index else float("nan")
        f = float(get("lockin", "resonance_hz"))
        edge = _true(get("lockin", "at_band_edge"))
        h = per.get(post)
        mp = float(np.max(h)) if h is not None else float("nan")
        mf = float(mc.freqs_hz[int(np.argmax(h))]) if h is not None else float("nan")
        mred = (100 * (mpk["a0"] - mp) / mpk["a0"] if "a0" in mpk and h is not None
                else float("nan"))
        red = float(get("lockin", "reduction_vs_a0_pct"))

        def ref(text: str, post: str = post) -> str:
            return "(reference)" if post == "a0" else text
        rows.append({
            "posture": posture_label(post),
            "peak STHT, study (ratio of maxima)": sig(get("peak_ratio", "peak")),
            "peak STHT, lock-in": sig(get("lockin", "peak")),
            "peak STHT, H1": sig(get("h1", "peak")),
            "frequency of peak (Hz)": f"{f:.1f}" + (" (at band edge)" if edge else ""),
            "reduction vs a0 (%), study": ref(fixed(get("peak_ratio", "reduction_vs_a0_pct"))),
            "reduction vs a0 (%), lock-in": ref(fixed(red)),
            "reduction vs a0 (%), H1": ref(fixed(get("h1", "reduction_vs_a0_pct"))),
            "model peak STHT": sig(mp), "model resonance (Hz)": fixed(mf, 2),
            "model reduction (%)": ref(fixed(mred)),
            "lock-in − model peak (%)": fixed(100 * (float(get("lockin", "peak")) - mp) / mp),
            "lock-in − model reduction (pp)": fixed(red - mred) if post != "a0" else "–"})
    return pd.DataFrame(rows)


def _plain_summary(an: SessionAnalysis, peaks: pd.DataFrame) -> str:
    p = peaks[(peaks.location == "head")].set_index(["posture", "estimator"])
    if ("a0", "lockin") not in p.index:
        return "<p>No a0 (reference posture) trials: no reductions can be given.</p>"
    def val(post: str, est: str, col: str) -> Any:
        return p[col].get((post, est), float("nan"))

    parts = [f"Without backrest (a0) the head STHT peaked at "
             f"{sig(val('a0', 'lockin', 'peak'), 3)} (lock-in) at "
             f"{float(val('a0', 'lockin', 'resonance_hz')):.1f} Hz"
             + (" — at the edge of the tested band"
                if _true(val("a0", "lockin", "at_band_edge")) else "") + "."]
    reds = []
    for post in an.postures():
        if post == "a0" or (post, "lockin") not in p.index:
            continue
        study = val(post, "peak_ratio", "reduction_vs_a0_pct")
        reds.append(f"{posture_label(post)} "
                    f"{fixed(val(post, 'lockin', 'reduction_vs_a0_pct'))} %"
                    + (f" (study method {fixed(study)} %)" if (post, "peak_ratio") in p.index
                       else ""))
    if reds:
        parts.append("Peak reduction vs a0: " + "; ".join(reds) + ".")
    parts.append(f"{len(an.usable())} of {len(an.trials)} trials analysed.")
    if an.truncated:
        parts.append("<span class='warn'>The recording is truncated.</span>")
    return f"<p class='summary'>{' '.join(parts)}</p>"


def _trials_tables(an: SessionAnalysis, trials: pd.DataFrame) -> str:
    cols = {"trial_id": "trial", "posture": "posture", "frequency_hz": "frequency (Hz)",
            "repeat": "repeat", "status": "status", "reason": "reason",
            "f_plate_hz": "measured drive (Hz)", "seat_plate_ratio": "seat/plate amplitude",
            "flags": "flags", "usable": "analysed"}
    t = trials[[c for c in cols if c in trials.columns]].copy()
    if "f_plate_hz" in t and "f_seat_hz" in trials:
        t["f_plate_hz"] = t["f_plate_hz"].fillna(trials["f_seat_hz"])
    t["posture"] = [posture_label(p) for p in t["posture"]]
    t["frequency_hz"] = [fixed(v, 1) for v in t["frequency_hz"]]
    if "f_plate_hz" in t:
        t["f_plate_hz"] = [fixed(v, 3) for v in t["f_plate_hz"]]
    if "seat_plate_ratio" in t:
        t["seat_plate_ratio"] = [fixed(v, 3) for v in t["seat_plate_ratio"]]
    t["flags"] = [str(f).replace(";", ", ") if isinstance(f, str) else "" for f in t["flags"]]
    t = t.rename(columns=cols)
    bad = t[trials["status"] != "completed"]
    out = ""
    if len(bad):
        out += ("<p>Trials not analysed (skipped, aborted or invalid), with the reason given "
                "at the time:</p>" + _table_html(bad[["trial", "posture", "frequency (Hz)",
                                                     "repeat", "status", "reason"]]))
    else:
        out += "<p>Every scheduled trial was completed.</p>"
    out += details(f"All {len(t)} trials (click to open)", _table_html(t))
    return out


def _flags_html(an: SessionAnalysis) -> str:
    counts: dict[str, list[str]] = {}
    for r in an.trials:
        for f in r.flags:
            counts.setdefault(f, []).append(r.trial_id)
    if not counts:
        return "<p>No quality flags were raised.</p>"
    rows = [{"flag": f, "trials": str(len(ids)),
             "meaning": FLAG_TEXT.get(f, ""), "which": ", ".join(ids[:8])
             + (" …" if len(ids) > 8 else "")} for f, ids in sorted(counts.items())]
    return (_table_html(pd.DataFrame(rows))
            + "<p class='note'>Flags marked 'trial excluded' remove the trial from the curves; "
              "the others are reported and the trial is kept.</p>")


def _exposure_html(an: SessionAnalysis, exp: pd.DataFrame, summary: dict[str, Any],
                   figure: str) -> str:
    """The exposure section: the subject's dose, its split, the guard's figure, per attempt."""
    ex = an.exposure
    if ex is None:
        return "<p>No seat data: no exposure figures.</p>"
    unit = "m/s<sup>1.75</sup>"
    resumed = ex.carried > 0 and math.isfinite(ex.guard)
    subject_total = ex.guard if resumed else ex.total
    verdict = ("below the EU action value" if subject_total < VDV_ACTION else
               "<span class='warn'>above the EU action value</span>"
               if subject_total < VDV_LIMIT else
               "<span class='warn'>above the EU limit value</span>")
    text = (f"<p>The subject's dose at the seat, every second of the session counted (prompts, "
            "frequency lock, settle time, holds and rests; trials skipped, aborted or redone "
            f"as much as completed ones): <b>{sig(subject_total, 3)} {unit}</b>, {verdict} "
            f"(EU Directive 2002/44/EC: action value {VDV_ACTION}, limit {VDV_LIMIT} {unit})."
            "</p>")
    if resumed:
        text += (f"<p>This session was resumed: its live guard carried over "
                 f"{sig(ex.carried, 3)} {unit} from the interrupted run and ended at "
                 f"{sig(ex.guard, 3)} {unit}, the figure above. This file's seat record "
                 f"({sig(ex.total, 3)} {unit}) holds the trials kept from the interrupted run "
                 "and everything after the resume, not the rest of the interrupted run.</p>")
    text += (f"<p>Of the seat record's {sig(ex.total, 3)} {unit}: holds "
             f"{sig(ex.holds, 3)} {unit} ({fixed(ex.share_pct(ex.holds))} % of the dose; the "
             f"completed trials' holds alone {sig(ex.holds_completed, 3)} {unit}), outside the "
             f"holds (frequency lock, settle time, motor ramps, rests) {sig(ex.outside_holds, 3)}"
             f" {unit} ({fixed(ex.share_pct(ex.outside_holds))} %). VDVs add by fourth powers, so "
             "the shares are of the dose Σ aw<sup>4</sup> dt. ")
    if math.isfinite(ex.guard) and not resumed:
        text += (f"The live exposure guard read {sig(ex.guard, 3)} {unit} at the end of the "
                 f"run ({fixed(100 * (ex.guard / ex.total - 1), 1)} % from the record's "
                 "figure: it weights on line with a causal digital filter, the analysis with "
                 "the analogue response over the whole record). ")
    text += (f"The analysed steady windows alone: {sig(summary['exposure']['steady_windows'], 3)}"
             f" {unit}.</p>")
    if ex.gaps_s > 0.5:
        text += (f"<p class='warn'>The seat record has {sig(ex.gaps_s, 3)} s without samples "
                 "between its first and last; that time is not counted.</p>")
    tab = pd.DataFrame({
        "trial": exp.trial_id, "attempt": [str(v) for v in exp.attempt],
        "posture": [posture_label(p) for p in exp.posture],
        "frequency (Hz)": [fixed(v, 1) for v in exp.frequency_hz], "status": exp.status,
        "VDV, prompt to end (m/s^1.75)": [sig(v, 3) for v in exp.vdv_attempt],
        "VDV, hold (m/s^1.75)": [sig(v, 3) for v in exp.vdv_hold],
        "steady window: Wk r.m.s. (m/s²)": [sig(v, 3) for v in exp.seat_aw_rms_m_s2],
        "steady window: VDV (m/s^1.75)": [sig(v, 3) for v in exp.seat_vdv],
        "steady window: crest factor": [sig(v, 3) for v in exp.seat_crest]})
    return (text + figure + details("Per attempt (click to open)", _table_html(tab))
            + "<p class='note'>Steady-window figures are the window's steady state (weighted "
              "as whole periods of the measured drive, so no filter start-up enters them); the "
              "crest factor of a pure sine is √2, and noise and the seat's own vibration raise "
              "it most where the weighted drive is weakest (the lowest frequencies).</p>")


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
    exp = exposure_frame(an)
    files = [out / "trials.csv", out / "curves.csv", out / "summary.json"]
    trials.to_csv(files[0], index=False)
    curves[curves.estimator.isin(["peak_ratio", "lockin", "h1"])].to_csv(files[1], index=False)
    files[2].write_text(json.dumps(summary, indent=2))
    figs = {"fig_locations": fig_locations(an, curves),
            "fig_postures": fig_postures(an, curves),
            "fig_model": fig_model(an, curves, mc),
            "fig_peak_ratio_bias": fig_bias(bias),
            "fig_exposure": fig_exposure(an, exp)}
    for stem, rendered in figs.items():
        files += rendered.write(out, stem)
    table = summary_table(peaks)
    fig = Figures()
    rep_note = repeat_note(curves)

    ref_label = "model (nominal)"
    fb = pd.DataFrame(summary["forehead_minus_backhead"])
    if len(fb):
        fb = pd.DataFrame({"posture": [posture_label(p) for p in fb.posture],
                           "estimator": [EST_LABEL.get(e, e) for e in fb.estimator],
                           "mean forehead − back of head": [sig(v, 3) for v in fb.mean_difference],
                           "largest difference": [sig(v, 3) for v in fb.max_difference],
                           "at (Hz)": [fixed(v, 1) for v in fb.at_frequency_hz]})
    bh = bias[bias.location == "head"].sort_values("frequency_hz")
    bias_tab = pd.DataFrame({"frequency (Hz)": [fixed(v, 1) for v in bh.frequency_hz],
                             "mean bias (%)": [fixed(100 * v, 2) for v in bh.bias_mean],
                             "SD (%)": [fixed(100 * v, 2) for v in bh.bias_sd],
                             "trials": [str(int(v)) for v in bh.n]})
    model_rows = pd.DataFrame(summary["model"])
    lk = peaks[(peaks.location == "head") & (peaks.estimator == "lockin")].set_index("posture")
    mtab = pd.DataFrame([{"model": r["model"], "posture": posture_label(r["posture"]),
                          "model peak STHT": sig(r["peak"]),
                          "model resonance (Hz)": fixed(r["resonance_hz"], 2),
                          "measured peak, lock-in": sig(lk.peak.get(r["posture"])),
                          "measured frequency of peak (Hz)":
                              fixed(lk.resonance_hz.get(r["posture"]), 1),
                          "measured − model peak (%)":
                              fixed(100 * (lk.peak.get(r["posture"], np.nan) - r["peak"])
                                    / r["peak"])}
                         for r in model_rows.to_dict(orient="records")])
    sections = [
        ("Summary", _plain_summary(an, peaks)),
        ("Session", _header(an, len(an.usable()))),
        ("Methods", _methods(an, curves)),
        ("Head STHT peaks per posture",
         _table_html(_peaks_table(peaks, mc, ref_label))
         + "<p class='note'>Head = mean of the forehead's and the back of the head's STHT (the "
           "study's definition). Peak: the maximum of each posture's curve (repeats "
           "averaged) over the tested frequencies. Frequency of peak from "
           "the lock-in curve; '(at band edge)': the peak lies at the lowest or highest tested "
           "frequency, so the resonance may lie outside the band. Model: 4-DOF human–chair "
           "model with nominal parameters, peak within the tested band; pp = percentage "
           "points.</p>"),
        ("STHT curves",
         fig(figs["fig_postures"],
             "Head STHT (the mean of the forehead's and the back of the head's STHT) against "
             "drive frequency for each posture. Left: lock-in estimate; right: the study's "
             "ratio of maxima. "
             + rep_note)
         + fig(figs["fig_locations"],
               "Forehead (dashed), back of head (dotted) and head, the mean of the two STHTs "
               "(solid), lock-in estimate, one panel per posture; dash-dot grey: head, study's "
               "ratio of maxima. "
               + rep_note)),
        ("Measured vs model",
         fig(figs["fig_model"],
             "Measured head STHT (circles: lock-in, ± 1 SD of repeats; crosses: study's ratio "
             "of maxima) and the 4-DOF model: nominal parameters (grey)"
             + (", and the simulated subject's true parameters (dotted)"
                if "model (subject, true)" in mc.curves else "") + ". The model gives the "
             "head's centre of mass; the measured head is the study's, the mean of the two "
             "sensors' STHT, as the study compared them.")
         + _table_html(mtab)),
        ("Forehead vs back of head",
         (_table_html(fb) if len(fb) else "<p>–</p>")
         + "<p class='note'>STHT difference forehead − back of head over the tested "
           "frequencies (mean, and the largest with its frequency). The forehead reads higher "
           "because the head nods about the neck.</p>"),
        ("Bias of the study's ratio of maxima",
         fig(figs["fig_peak_ratio_bias"],
             "Ratio of maxima divided by the lock-in estimate, minus one, per frequency and "
             "location (head: the mean of the two sensors' ratios of maxima over the mean of "
             "their lock-in STHTs); error bars ± 1 SD over trials. Where the drive is weak "
             "(low frequencies) noise inflates every maximum: the seat's pulls the ratio "
             "toward 1, a head sensor's pushes it up, the more the smaller its signal; "
             "movement spikes and harmonics push it up.")
         + _table_html(bias_tab)),
        ("Exposure (seat, ISO 2631-1 Wk)", _exposure_html(an, exp, summary, fig(
            figs["fig_exposure"],
            "Top: the seat's cumulative VDV (Σ aw<sup>4</sup> dt)<sup>1/4</sup> over the "
            "session, from the whole seat record (black) and as the live exposure guard read it "
            "during the run (dotted); shaded: the holds (posture colours; hatched: holds of "
            "trials not completed); dashed: the EU action and limit values when within range. "
            "Bottom: "
            "each trial attempt's VDV from its prompt to its end (light) and over its hold "
            "(dark; hatched: not completed)."))),
        ("Trials", _trials_tables(an, trials)),
        ("Quality flags", _flags_html(an)),
        ("All peaks (every estimator and location)",
         details("Table (click to open)", _table_html(peaks.assign(
             posture=[posture_label(p) for p in peaks.posture],
             estimator=[EST_LABEL.get(e, e) for e in peaks.estimator])))),
    ]
    page = out / "report.html"
    page.write_text(html_page(f"Seat-to-head transmissibility: subject {an.subject}",
                              sections))
    files.append(page)
    return SessionReport(out, page, files, table, summary)
