"""Scaling of WIT raw int16 values to physical units (see docs/witmotion.md)."""

from __future__ import annotations

#: int16 full-scale divisor shared by every scaled quantity.
RAW_FULL_SCALE = 32768.0

#: Accelerometer full scale, g (a = r / 32768 * 16).
ACC_FULL_SCALE_G = 16.0

#: Angle full scale, degrees (angle = r / 32768 * 180).
ANGLE_FULL_SCALE_DEG = 180.0

#: Default gyro full scale, deg/s: every vendor source uses 2000. 4000 deg/s on some G4K units
#: is unconfirmed by any vendor source (docs/witmotion.md), kept as a setting only.
GYRO_FULL_SCALE_DPS_DEFAULT = 2000.0

#: Temperature LSB, degC (T = r / 100).
TEMP_LSB_C = 0.01

#: Pitch is an Euler elevation angle (documented ±90°); a 20-byte packet whose pitch is beyond
#: this is taken for misaligned bytes. One degree of margin, so that a firmware rounding near
#: ±90° (a vertical mounting) is not dropped silently (docs/witmotion.md, vector V18).
PITCH_LIMIT_DEG = 91.0

#: Magnetometer scale by the MAGSENSOR register (0x72), µT per count (the vendor's Java SDK);
#: other types are left in counts.
MAG_UT_PER_COUNT = {2: 0.15, 3: 0.013, 4: 0.058, 5: 0.098, 6: 1 / 150, 7: 0.020}


def acc_g(raw: float) -> float:
    """Acceleration in g from a raw int16."""
    return raw / RAW_FULL_SCALE * ACC_FULL_SCALE_G


def gyro_dps(raw: float, full_scale_dps: float = GYRO_FULL_SCALE_DPS_DEFAULT) -> float:
    """Angular rate in deg/s from a raw int16, for a gyro full scale in deg/s."""
    return raw / RAW_FULL_SCALE * full_scale_dps


def angle_deg(raw: float) -> float:
    """Angle in degrees from a raw int16."""
    return raw / RAW_FULL_SCALE * ANGLE_FULL_SCALE_DEG


def temp_c(raw: float) -> float:
    """Temperature in degC from a raw int16."""
    return raw * TEMP_LSB_C


def raw_from_g(a_g: float) -> int:
    """Nearest raw int16 for an acceleration in g, saturated at full scale."""
    return _sat(round(a_g / ACC_FULL_SCALE_G * RAW_FULL_SCALE))


def raw_from_dps(w_dps: float, full_scale_dps: float = GYRO_FULL_SCALE_DPS_DEFAULT) -> int:
    """Nearest raw int16 for an angular rate in deg/s, saturated at full scale."""
    return _sat(round(w_dps / full_scale_dps * RAW_FULL_SCALE))


def raw_from_deg(angle: float) -> int:
    """Nearest raw int16 for an angle in degrees, saturated at full scale."""
    return _sat(round(angle / ANGLE_FULL_SCALE_DEG * RAW_FULL_SCALE))


def _sat(r: int) -> int:
    return max(-32768, min(32767, int(r)))


def mag_ut(raw: float, mag_type: int) -> float | None:
    """Magnetic field in µT from raw counts, for the magnetometer type of register 0x72; None
    for a type without a documented scale (docs/witmotion.md D5)."""
    scale = MAG_UT_PER_COUNT.get(mag_type)
    return None if scale is None else raw * scale
