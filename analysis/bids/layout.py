"""What a Motion-BIDS dataset of our sessions says: names, channels, units and the sidecars'
fixed text (BIDS 1.10, the ``motion`` datatype). Standard library only.

- One *tracking system* per IMU (``tracksys-forehead|backhead|seat|plate``): each sensor has
  its own clock and sample count, which is what BIDS calls a tracking system.
- ``task`` is the protocol's name; the postures and frequencies are conditions within it, in
  the events files (``trial_type`` = posture).
- ``ses-1``, ``ses-2``, ... number each subject's sessions in recording order; the session
  file's id is kept in ``sub-X_sessions.tsv``.
- Acceleration in m/s^2 (g x 9.80665, written to 9 significant digits so that the recorded
  float32 comes back exactly); angular rate deg/s, angles deg, temperature oC (CMIXF units;
  in BIDS "g" would read as gram).
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass

#: The BIDS version the dataset follows (accepted by bids-validator 3.0.2).
BIDS_VERSION = "1.10.0"
NAME = "Seat-to-head transmissibility under vertical whole-body vibration"


@dataclass(frozen=True)
class Channel:
    """One session column as a BIDS channel."""

    type: str  #: BIDS channel type (upper case, the validator checks the enum)
    component: str
    units: str
    to_bids: float = 1.0  #: session units -> BIDS units (g -> m/s^2 for acceleration)


def channels(g_m_s2: float) -> dict[str, Channel]:
    """Session column -> BIDS channel, in the column order of ``*_motion.tsv`` (after the
    latency column)."""
    return {
        "ax": Channel("ACCEL", "x", "m/s^2", g_m_s2), "ay": Channel("ACCEL", "y", "m/s^2", g_m_s2),
        "az": Channel("ACCEL", "z", "m/s^2", g_m_s2),
        "wx": Channel("GYRO", "x", "deg/s"), "wy": Channel("GYRO", "y", "deg/s"),
        "wz": Channel("GYRO", "z", "deg/s"),
        "roll": Channel("ORNT", "x", "deg"), "pitch": Channel("ORNT", "y", "deg"),
        "yaw": Channel("ORNT", "z", "deg"),
        "temp_c": Channel("MISC", "n/a", "oC"),
    }


#: Every ``*ChannelCount`` key the motion sidecar recommends (zeros included). ``MISC`` is
#: spelled as the pinned validator's schema spells it.
COUNT_TYPES = ("ACCEL", "ANGACCEL", "GYRO", "JNTANG", "LATENCY", "MAGN", "MISC", "ORNT", "POS",
               "VEL")
PLACEMENT_TEXT = {
    "forehead": "forehead (head response, front)",
    "backhead": "back of the head (head response, back)",
    "seat": "seat surface under the subject (vibration input to the body)",
    "plate": "shaker plate (excitation)",
}
CHANNEL_COLUMNS = ("name", "component", "type", "tracked_point", "units", "placement",
                   "reference_frame")
CHANNELS_JSON = {"reference_frame": {
    "Description": "frame the x, y, z components refer to",
    "Levels": {"sensor": {
        "Description": "the IMU's own axes as printed on its case; the sensor is strapped on "
                       "without aligning them to the body or the seat",
        "RotationRule": "right-hand"}}}}
TASK_DESCRIPTION = ("seated on a vertically vibrating seat at fixed frequencies, in the "
                    "postures of the protocol (trial_type in the events file)")
#: The events files' columns and their descriptions (None: defined by BIDS).
EVENT_COLUMNS: dict[str, dict[str, object] | None] = {
    "onset": None, "duration": None,
    "trial_type": {"Description": "posture of the trial (the study's condition)"},
    "trial_id": {"Description": "the protocol's trial identifier (posture-frequency-repeat)"},
    "frequency_hz": {"Description": "nominal vibration frequency of the trial", "Units": "Hz"},
    "repeat": {"Description": "repeat number of this posture and frequency (1-based)"},
    "attempt": {"Description": "attempt number: a redone trial has a second row, attempt 2"},
    "status": {"Description": "outcome of the attempt",
               "Levels": {"completed": "held the posture through the steady window",
                          "skipped": "skipped by the operator",
                          "aborted": "stopped before its end",
                          "invalid": "recorded but marked unusable"}},
    "reason": {"Description": "why the trial was skipped, aborted or invalid (n/a otherwise)"},
    "hold_onset": {"Description": "start of the steady window used for analysis, from the "
                                  "same origin as onset", "Units": "s"},
    "hold_duration": {"Description": "length of the steady window", "Units": "s"},
}
PARTICIPANT_COLUMNS = ("participant_id", "age", "mass_kg", "height_m", "simulated")
#: participants.tsv holds the pseudonymous id and these optional facts only, never a name.
PARTICIPANT_FACTS = {"age": "age_years", "mass_kg": "mass_kg", "height_m": "height_m"}
PARTICIPANTS_JSON = {
    "age": {"Description": "age of the participant", "Units": "year"},
    "mass_kg": {"Description": "body mass", "Units": "kg"},
    "height_m": {"Description": "body height", "Units": "m"},
    "simulated": {"Description": "whether the sessions come from the simulated rig",
                  "Levels": {"yes": "simulated rig, no sensor", "no": "recorded by sensors"}},
}


class BidsError(Exception):
    """The sessions cannot be exported as given (the message says why)."""


def label(text: str, what: str) -> str:
    """A BIDS label (letters and digits) from an id: other characters are dropped."""
    out = re.sub(r"[^0-9A-Za-z]", "", text)
    if not out:
        raise BidsError(f"{what} {text!r} has no letter or digit to make a BIDS label of")
    return out


def posture_levels(protocol_text: str) -> dict[str, str]:
    """The protocol's postures and their instructions (empty when the text is not TOML)."""
    try:
        doc = tomllib.loads(protocol_text)
    except tomllib.TOMLDecodeError:
        return {}
    postures = doc.get("postures", {})
    return {str(k): str(v.get("instruction", k)) for k, v in postures.items()
            if isinstance(v, dict)}


def events_json(levels: dict[str, str], software: str) -> dict[str, object]:
    """The events sidecar: every column described, the postures as levels."""
    cols = {k: v for k, v in EVENT_COLUMNS.items() if v}
    if levels:
        cols["trial_type"] = {**EVENT_COLUMNS["trial_type"], "Levels": levels}  # type: ignore[dict-item]
    return {"StimulusPresentation": {"SoftwareName": "wbv-lab protocol runner",
                                     "SoftwareVersion": software}, **cols}


def readme(simulated: bool) -> str:
    """The dataset's README.md; says so when any session is simulated."""
    text = (f"# {NAME}\n\nFour IMUs (forehead, back of the head, seat, shaker plate), one "
            "tracking system each; the trials in the events files (trial_type = posture). "
            "Exported by wbv-lab (`analyze export-bids`).\n")
    if simulated:
        text += ("\n**Simulated data**: some or all sessions come from the simulated rig, not "
                 "from sensors (participants.tsv, column simulated).\n")
    return text
