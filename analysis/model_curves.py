"""The model's |STHT| curves for a session's postures: nominal, and the simulated subject's
true parameters when the session records them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from analysis.trials import SessionAnalysis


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
