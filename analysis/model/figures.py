"""Paper-style figures of the model: STHT curves, peaks per posture, (K, C) sweep surfaces.

Built on ``matplotlib.figure.Figure`` (no pyplot state, no display needed), so they render
headless and can be reused by the report.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from analysis.model.design import DesignResult, SweepResult
from analysis.model.params import POSTURES
from analysis.model.response import PostureTable


def _figure(width_in: float, height_in: float) -> Figure:
    return Figure(figsize=(width_in, height_in), layout="constrained")


def plot_stht_curves(
    curves: pd.DataFrame,
    *,
    title: str = "Model seat-to-head transmissibility by posture",
    measured: pd.DataFrame | None = None,
) -> Figure:
    """STHT magnitude against frequency (Hz), one line per posture column of ``curves``.

    ``curves`` has a ``frequency_hz`` column and one column per posture (as from
    ``curves_table``). ``measured`` (optional, same layout) is drawn as markers in the matching
    colours, for comparing measurement with model.
    """
    fig = _figure(7.0, 5.6)
    ax = fig.add_subplot()
    f = curves["frequency_hz"].to_numpy()
    names = [c for c in curves.columns if c != "frequency_hz"]
    colours = _colours(len(names))
    for name, colour in zip(names, colours, strict=True):
        label = f"{name}: {POSTURES[name].label}" if name in POSTURES else name
        style = "--" if name == "a0" else "-"
        ax.plot(f, curves[name].to_numpy(), style, color=colour, lw=1.6, label=label)
        if measured is not None and name in measured.columns:
            ax.plot(measured["frequency_hz"], measured[name], "o", color=colour, ms=4, mfc="none")
    ax.axhline(1.0, color="0.5", lw=0.8, ls=":")
    ax.set_xlim(f.min(), f.max())
    ax.set_xlabel("Frequency (Hz)")
    ax.set_ylabel("STHT |head / seat| (-)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    # Below the axes: inside, eight entries would hide the curves they name.
    fig.legend(
        title="Posture (backrest contacts)", ncols=2, frameon=False, loc="outside lower center"
    )
    return fig


def plot_posture_peaks(
    table: PostureTable, *, title: str = "Model STHT peak and resonance by posture"
) -> Figure:
    """Two panels: peak STHT per posture (labelled with the reduction vs a0, %) and resonance."""
    df = table.to_pandas()
    fig = _figure(7.0, 4.6)
    ax_peak, ax_res = fig.subplots(2, 1, sharex=True)
    x = np.arange(len(df))
    colours = _colours(len(df))
    bars = ax_peak.bar(x, df["peak"], color=colours, edgecolor="0.2", lw=0.6)
    for bar, red in zip(bars, df["reduction_pct"], strict=True):
        ax_peak.annotate(
            f"{red:.1f} %" if abs(red) > 1e-9 else "ref.",
            (bar.get_x() + bar.get_width() / 2, bar.get_height()),
            ha="center", va="bottom", fontsize=8, xytext=(0, 2), textcoords="offset points",
        )  # fmt: skip
    ax_peak.set_ylim(1.0, float(df["peak"].max()) * 1.06)
    ax_peak.set_ylabel("Peak STHT (-)")
    ax_peak.set_title(title + "\n(bar labels: peak reduction vs a0)")
    ax_peak.grid(True, axis="y", alpha=0.3)
    ax_res.bar(x, df["resonance_hz"], color=colours, edgecolor="0.2", lw=0.6)
    ax_res.set_ylabel("Resonance (Hz)")
    ax_res.grid(True, axis="y", alpha=0.3)
    short = {"no backrest": "none", "head": "H", "chest back": "C", "waist back": "W"}
    ticks = [
        f"{p}\n" + "+".join(short[part] for part in lab.split(" + "))
        for p, lab in zip(df["posture"], df["label"], strict=True)
    ]
    ax_res.set_xticks(x, ticks)
    ax_res.set_xlabel("Posture (backrest contacts: H head, C chest back, W waist back)")
    return fig


_SURFACE_LABELS = {
    "peak": ("Peak STHT (-)", "Peak STHT over 1-20 Hz"),
    "resonance_hz": ("Resonance (Hz)", "Resonance frequency"),
    "area": ("Area under STHT (Hz)", "Area under STHT over 1-20 Hz"),
}


def plot_sweep(
    result: SweepResult,
    surface: str = "peak",
    *,
    optima: Sequence[DesignResult] = (),
) -> Figure:
    """Filled contour of one sweep surface over contact stiffness (kN/m) and damping (N·s/m).

    ``surface`` is ``peak``, ``resonance_hz`` or ``area``; ``optima`` are marked and labelled.
    """
    if surface not in _SURFACE_LABELS:
        raise ValueError(f"surface must be one of {', '.join(_SURFACE_LABELS)}")
    values = {"peak": result.peak, "resonance_hz": result.resonance_hz, "area": result.area}[
        surface
    ]
    unit_label, what = _SURFACE_LABELS[surface]
    fig = _figure(6.4, 4.8)
    ax = fig.add_subplot()
    k_kn = result.stiffness_n_per_m / 1e3
    c = result.damping_ns_per_m
    filled = ax.contourf(k_kn, c, values.T, levels=20, cmap="viridis")
    lines = ax.contour(k_kn, c, values.T, levels=10, colors="white", linewidths=0.5, alpha=0.7)
    ax.clabel(lines, fontsize=7, fmt="%.4g")
    fig.colorbar(filled, ax=ax, label=unit_label)
    markers = {"peak": ("*", "red"), "area": ("X", "orange")}
    for opt in optima:
        marker, colour = markers.get(opt.objective, ("o", "red"))
        ax.plot(
            opt.stiffness_n_per_m / 1e3, opt.damping_ns_per_m, marker, color=colour, ms=14,
            mec="black", clip_on=False, zorder=5,
            label=f"min {opt.objective}: K={opt.stiffness_n_per_m / 1e3:.2f} kN/m, "
            f"C={opt.damping_ns_per_m:.0f} N·s/m" + (" (boundary)" if opt.on_boundary else ""),
        )  # fmt: skip
    if optima:
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), frameon=False, fontsize=8)
    ax.set_xlabel("Contact stiffness K (kN/m)")
    ax.set_ylabel("Contact damping C (N·s/m)")
    ax.set_title(f"{what}, posture {result.posture}, all contacts (K, C)")
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = 200) -> Path:
    """Write ``fig`` as PNG at ``dpi``; creates the parent folder. Returns the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    return out


def _colours(n: int) -> list[tuple[float, float, float, float]]:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]
