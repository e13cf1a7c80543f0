"""The published study's own results (``docs/study.md``; its data are not public).

Shown beside a cohort's results for plausibility, never used in a computation.
"""

from __future__ import annotations

#: mean measured peak head STHT per posture (the study's ratio of maxima)
PEAK_STHT = {"a0": 3.45, "a1": 2.74, "a2": 3.06, "a3": 3.30}
#: mean peak reduction vs a0 per posture, %
REDUCTION_PCT = {"a1": 21.0, "a2": 11.0, "a3": 4.0}
#: frequency at which the measured a0 curve peaked, Hz
A0_PEAK_HZ = 2.0
#: range of the Pearson r between posture curves (all significant)
PEARSON_R = (0.79, 0.89)
#: the cohort: eight healthy males, 25-31 years, 56.5-95 kg
SUBJECTS = 8
