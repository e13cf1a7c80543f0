"""What every figure of the reports shares: matplotlib's Agg backend and style, one colour
and line style per posture, location and estimator, PNG and PDF output.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from daq.dsp.iso2631 import VDV_ACTION, VDV_LIMIT

#: One colour per posture, the same in every figure of the session and group reports.
POSTURE_COLORS = {"a0": "black", "a1": "tab:red", "a2": "tab:blue", "a3": "tab:green",
                  "a4": "tab:purple", "a5": "tab:orange", "a6": "tab:brown", "a7": "tab:gray"}


#: Line style and marker per head location (the colour is the posture's).
LOC_STYLE = {"forehead": ("--", "^"), "backhead": (":", "s"), "head": ("-", "o")}


EST_COLORS = {"peak_ratio": "tab:orange", "lockin": "black", "h1": "tab:cyan"}


YLABEL = "STHT |head/seat| (-)"


XLABEL = "Frequency (Hz)"


plt.rcParams.update({"figure.dpi": 110, "savefig.dpi": 150, "font.size": 9,
                     "axes.grid": True, "grid.alpha": 0.3, "axes.spines.top": False,
                     "axes.spines.right": False, "legend.frameon": False})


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


def render(fig: Any) -> Rendered:
    out = {}
    for fmt in ("png", "pdf"):
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, bbox_inches="tight")
        out[fmt] = buf.getvalue()
    plt.close(fig)
    return Rendered(**out)


def grid(n: int) -> tuple[Any, list[Any]]:
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.7 * rows), sharex=True,
                             sharey=True, squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, list(axes.flat)


def suptitle(fig: Any, text: str) -> None:
    fig.suptitle(text, fontsize=10, fontweight="bold")


def band(ax: Any) -> None:
    ax.set_xlabel(XLABEL)
    ax.set_ylabel(YLABEL)


def limit_lines(ax: Any, ymax: float) -> None:
    for val, name, c in ((VDV_ACTION, "EU action value", "tab:orange"),
                         (VDV_LIMIT, "EU limit value", "tab:red")):
        if val < 2.5 * ymax:
            ax.axhline(val, color=c, ls="--", lw=1, label=f"{name} {val} m/s$^{{1.75}}$")
