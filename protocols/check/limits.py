"""The limits of the rig check, in one table: ``docs/rig-check.md`` prints the same table (a
test holds the two together).

Each limit has its value, its unit, what it bounds and where the value comes from: a document
of this repository, or "our assumption" where no document settles it. No real WT9011G4K has
been measured with this software: the limits for the part are those of its class (consumer
MEMS), not of the part.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Limit:
    """One row of the table."""

    key: str
    value: float
    unit: str
    meaning: str
    source: str


#: the frequency at which the phase of a transmissibility is budgeted (the study's top), Hz
PHASE_BUDGET_AT_HZ = 5.0

_ROWS = (
    Limit("rate_warn", 0.01, "fraction",
          "delivered rate (from sample indices) off the configured rate by more: warn",
          "our assumption: a part's own oscillator is good to ~1 % (one third-party capture "
          "of a WT9011DCL: 0.7 % slow, docs/witmotion.md)"),
    Limit("rate_fail", 0.05, "fraction",
          "delivered rate off the configured rate by more: fail",
          "the runner's watchdog warns at 95 % of the configured rate (daq/sensor.py)"),
    Limit("checksum_fail", 0.001, "fraction of frames",
          "checksum failures per frame received above this: fail (any: warn)",
          "our assumption: a sound USB link loses none"),
    Limit("skipped_fail", 0.01, "fraction of bytes",
          "bytes outside any valid frame above this: fail (another packet layout, a noisy line)",
          "our assumption: a clean stream skips none; another WIT product's 28-byte 0x61 "
          "packet skips 8 bytes of every 28 (docs/witmotion.md, V12)"),
    Limit("drops_fail", 0.001, "fraction of samples",
          "samples lost per the sample-time model above this: fail (any: warn)",
          "our assumption: 0.1 % lost leaves every 1 s window of a trial usable"),
    Limit("gravity_tol", 0.05, "g",
          "|mean acceleration| at rest differs from 1 g by more: fail",
          "our assumption: a consumer MEMS accelerometer's zero-g offset is tens of mg per axis"),
    Limit("tilt_warn", 30.0, "degrees",
          "gravity further than this from the axis the rig file expects: warn",
          "our assumption: a patch stuck on by hand sits within ~30° of its intended axis"),
    Limit("upside_down", 120.0, "degrees",
          "gravity further than this from the expected axis: the patch is upside down: fail",
          "geometry: more than 90° means the patch faces the other way"),
    Limit("noise_density", 400.0, "µg/√Hz",
          "accelerometer noise density at rest (1-8 Hz band) above this: fail",
          "consumer MEMS class: the noisiest common part of the class is specified at "
          "400 µg/√Hz (docs/rig-check.md); the WT9011G4K's part is not documented, so "
          "our assumption is that it is no worse"),
    Limit("bandwidth_min", 10.0, "Hz",
          "bandwidth register (digital low-pass) below this: warn (it cuts into 1-5 Hz)",
          "twice the study's top frequency, 5 Hz (docs/study.md)"),
    Limit("phase_budget", 1.0, "degrees at 5 Hz",
          "clock offset between any two sensors, as a phase error at 5 Hz: fail above",
          "our assumption: 1° is a tenth of the smallest phase step the model's fit resolves"),
    Limit("drift_budget", 1.0, "degrees at 5 Hz",
          "change of a sensor's clock offset over the taps, as a phase at 5 Hz: fail above",
          "the same budget: a drift that spends it within the check spends it within a trial"),
    Limit("taps_min", 3.0, "taps",
          "taps every sensor must see for the offsets to count",
          "our assumption: three agree or show the odd one"),
    Limit("plate_moving", 0.002, "g r.m.s.",
          "the plate's vertical acceleration in the drive step below this: not moving: fail",
          "the study's drive (3 mm) gives 8.5-213 mg r.m.s. at 1-5 Hz; a part's noise at rest "
          "is under 1 mg r.m.s. (the simulator's: 0.7 mg)"),
    Limit("frequency_tol", 0.1, "Hz",
          "plate frequency off the commanded one by more: the runner would not lock: fail",
          "the protocols' frequency_tolerance_hz default (protocols/definition.py)"),
    Limit("seat_gain_tol", 0.05, "fraction",
          "seat/plate amplitude ratio differs from 1 by more: fail",
          "the study found seat and plate 'highly similar' (docs/study.md); 5 % is our reading"),
    Limit("seat_phase_tol", 3.0, "degrees",
          "seat/plate phase differs from 0 by more: fail",
          "our assumption: three times the sync budget; a rigid seat adds no phase at 1-5 Hz"),
    Limit("thd_warn", 0.05, "fraction",
          "harmonic distortion (2nd-5th over the drive) of the plate or seat above this: warn",
          "our assumption: a crank-driven plate is sinusoidal to a few %"),
    Limit("thd_fail", 0.15, "fraction",
          "harmonic distortion above this: fail (a loose patch or a rattling mount)",
          "our assumption"),
    Limit("certificate_age", 24.0, "hours",
          "daq run warns when the rig check given is older",
          "our assumption: one check per lab day"),
)

LIMITS: dict[str, Limit] = {row.key: row for row in _ROWS}


def limit(key: str) -> float:
    """The value of limit ``key``."""
    return LIMITS[key].value


def phase_deg_to_ms(deg: float, at_hz: float = PHASE_BUDGET_AT_HZ) -> float:
    """A phase (degrees) at ``at_hz`` as a time, ms: 1° at 5 Hz is 0.556 ms."""
    return deg / 360.0 / at_hz * 1e3


def sync_budget_ms() -> float:
    """The sync budget as a time, ms."""
    return phase_deg_to_ms(limit("phase_budget"))


def table_markdown() -> str:
    """The limits as the Markdown table of ``docs/rig-check.md``."""
    lines = ["| key | value | unit | what it bounds | source |", "|---|---|---|---|---|"]
    for r in _ROWS:
        lines.append(f"| {r.key} | {r.value:g} | {r.unit} | {r.meaning} | {r.source} |")
    return "\n".join(lines)

