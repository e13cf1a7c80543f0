"""Numbers and words of the reports: significant figures, p-values, json values, and the
labels of postures, locations, estimators and trial flags.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

LOC_LABEL = {"forehead": "forehead", "backhead": "back of head",
             "head": "head (mean of the two STHTs)"}


EST_LABEL = {"peak_ratio": "study (ratio of maxima)", "lockin": "lock-in", "h1": "H1"}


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


def jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def is_true(v: Any) -> bool:
    """A flag column's value as a bool (missing is False)."""
    return isinstance(v, bool | np.bool_) and bool(v)
