"""The report of one session: CSV tables, summary.json, figures and a self-contained HTML
page a researcher can send to a colleague.
"""

from __future__ import annotations

import html
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from analysis.model_curves import ModelCurves
from analysis.report import submit_figures
from analysis.report.format import (
    EST_LABEL,
    FLAG_TEXT,
    fixed,
    is_true,
    jsonable,
    posture_label,
    sig,
)
from analysis.report.html import Figures, details, html_page, table_html
from analysis.report.session_figures import (
    FIGURES,
    HELPER_FIGURES,
    curve_of,
    figure_inputs,
    session_figures,
)
from analysis.trials import SessionAnalysis, peaks_of
from daq.dsp.iso2631 import VDV_ACTION, VDV_LIMIT, vdv_total

if TYPE_CHECKING:
    from analysis.split import Helper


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
            fo = curve_of(curves, post, est, "forehead").set_index("frequency_hz").stht_mean
            ba = curve_of(curves, post, est, "backhead").set_index("frequency_hz").stht_mean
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
    out: dict[str, Any] = jsonable({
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


def summary_table(peaks: pd.DataFrame) -> pd.DataFrame:
    """The short printed table: head peak per posture by estimator, its frequency, reduction."""
    p = peaks[peaks.location == "head"].set_index(["posture", "estimator"])
    rows = []
    for post in sorted(set(peaks.posture)):
        def get(est: str, col: str, post: str = post) -> Any:
            return p.loc[(post, est), col] if (post, est) in p.index else float("nan")
        edge = is_true(get("lockin", "at_band_edge"))
        rows.append({"posture": post, "study": get("peak_ratio", "peak"),
                     "lock-in": get("lockin", "peak"), "H1": get("h1", "peak"),
                     "f_peak Hz": f"{float(get('lockin', 'resonance_hz')):.1f}"
                                  + ("*" if edge else ""),
                     "red. study %": get("peak_ratio", "reduction_vs_a0_pct")
                     if post != "a0" else float("nan"),
                     "red. lock-in %": get("lockin", "reduction_vs_a0_pct")
                     if post != "a0" else float("nan")})
    return pd.DataFrame(rows)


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
        damaged = [int(s.get("damaged_samples", 0)) for s in an.sensors]
        if any(damaged):  # recorded, then lost with a damaged part of the file
            sens["in damaged parts of the file"] = [str(n) for n in damaged]
        out += table_html(sens)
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
        edge = is_true(get("lockin", "at_band_edge"))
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
                if is_true(val("a0", "lockin", "at_band_edge")) else "") + "."]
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
                "at the time:</p>" + table_html(bad[["trial", "posture", "frequency (Hz)",
                                                     "repeat", "status", "reason"]]))
    else:
        out += "<p>Every scheduled trial was completed.</p>"
    out += details(f"All {len(t)} trials (click to open)", table_html(t))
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
    return (table_html(pd.DataFrame(rows))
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
    return (text + figure + details("Per attempt (click to open)", table_html(tab))
            + "<p class='note'>Steady-window figures are the window's steady state (weighted "
              "as whole periods of the measured drive, so no filter start-up enters them); the "
              "crest factor of a pure sine is √2, and noise and the seat's own vibration raise "
              "it most where the weighted drive is weakest (the lowest frequencies).</p>")


def write_session_report(an: SessionAnalysis, out_dir: str | Path,
                         helper: Helper | None = None) -> SessionReport:
    """Write trials.csv, curves.csv, summary.json, the figures and report.html into ``out_dir``
    (with a running ``helper`` process, ``HELPER_FIGURES`` are rendered there:
    ``analysis.report.submit_figures``, called here unless the caller did it sooner)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    trials = an.trials_frame()
    curves, mc, bias, exp = figure_inputs(an)
    peaks = peaks_of(curves)
    summary = summary_of(an, curves, peaks, bias, mc)
    files = [out / "trials.csv", out / "curves.csv", out / "summary.json"]
    trials.to_csv(files[0], index=False)
    curves[curves.estimator.isin(["peak_ratio", "lockin", "h1"])].to_csv(files[1], index=False)
    files[2].write_text(json.dumps(summary, indent=2))
    # a running helper process renders its share of the figures meanwhile (given them by the
    # caller already, or now)
    theirs = HELPER_FIGURES if helper is not None and helper.running else ()
    if theirs and helper is not None:
        submit_figures(helper, an)
    figs = session_figures([n for n in FIGURES if n not in theirs], an, curves, mc, bias, exp)
    if theirs and helper is not None:
        figs.update(helper.result())
    for stem in FIGURES:
        files += figs[stem].write(out, stem)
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
         table_html(_peaks_table(peaks, mc, ref_label))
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
         + table_html(mtab)),
        ("Forehead vs back of head",
         (table_html(fb) if len(fb) else "<p>–</p>")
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
         + table_html(bias_tab)),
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
         details("Table (click to open)", table_html(peaks.assign(
             posture=[posture_label(p) for p in peaks.posture],
             estimator=[EST_LABEL.get(e, e) for e in peaks.estimator])))),
    ]
    page = out / "report.html"
    page.write_text(html_page(f"Seat-to-head transmissibility: subject {an.subject}",
                              sections))
    files.append(page)
    return SessionReport(out, page, files, table, summary)
