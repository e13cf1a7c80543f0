"""The rig check's measurements: figures from the samples of one step, no I/O, no verdicts.

Every time here is the session clock, as the sensors stamp their samples
(``daq/sample_times.py``): what the check measures is what a session would record.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from daq.dsp.signals import drive_frequency, lockin_complex
from daq.stream import SampleBatch
from protocols.lock import FrequencyLock, LockState

FloatArray = NDArray[np.float64]
#: the band over which the noise density is read (under the part's low-pass), Hz
NOISE_BAND_HZ = (1.0, 8.0)
TAP_WINDOW_S = 0.06  #: half the window around a tap whose energy centroid is its time, s
TAP_MIN_G = 0.2  #: a tap moves the plate by at least this much (vertical, g)
TAP_GAP_S = 0.5  #: two taps are at least this far apart, s


@dataclass
class Record:
    """One sensor's samples over a step: session times (ns) and acceleration (g)."""

    t_ns: NDArray[np.int64]
    acc: FloatArray  #: (n, 3): ax, ay, az

    @classmethod
    def of(cls, batches: list[SampleBatch]) -> Record:
        """The samples of ``batches`` (one sensor's, in order)."""
        if not batches:
            return cls(np.empty(0, np.int64), np.empty((0, 3)))
        t = np.concatenate([b.t_ns for b in batches]).astype(np.int64)
        acc = np.column_stack([np.concatenate([b.columns[a] for b in batches]).astype(np.float64)
                               for a in ("ax", "ay", "az")])
        ok = np.isfinite(acc).all(axis=1)
        return cls(t[ok], acc[ok])

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(self.t_ns)

    @property
    def t_s(self) -> FloatArray:
        """Times, s, from the first sample."""
        return (self.t_ns - self.t_ns[0]) / 1e9 if self.n else np.empty(0)

    def rate_hz(self) -> float:
        """Samples per second over the record (NaN for fewer than two)."""
        if self.n < 2:
            return math.nan
        return float((self.n - 1) / ((self.t_ns[-1] - self.t_ns[0]) / 1e9))

    def vertical_g(self, gravity_unit: FloatArray | None = None) -> FloatArray:
        """Acceleration along gravity (g, up positive, gravity removed): projected on
        ``gravity_unit`` (the still step's) or on this record's mean."""
        u = gravity_unit if gravity_unit is not None else unit(self.acc.mean(axis=0))
        proj = self.acc @ u
        out: FloatArray = proj - float(np.median(proj))
        return out


def unit(v: FloatArray) -> FloatArray:
    """``v`` over its length."""
    n = float(np.linalg.norm(v))
    out: FloatArray = v / n if n > 0 else v
    return out


def axis_of(u: FloatArray) -> tuple[str, float]:
    """The sensor axis a unit vector lies along (``-z``) and how far off it, degrees."""
    i = int(np.argmax(np.abs(u)))
    off = math.degrees(math.acos(min(1.0, abs(float(u[i])))))
    return ("+" if u[i] > 0 else "-") + "xyz"[i], off


AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0),
        "+z": (0, 0, 1), "-z": (0, 0, -1)}


def angle_deg(a: FloatArray, b: FloatArray) -> float:
    """Angle between two directions, degrees."""
    c = float(np.dot(unit(a), unit(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def noise_density_ug(rec: Record, band_hz: tuple[float, float] = NOISE_BAND_HZ) -> list[float]:
    """Noise density of each axis at rest, µg/√Hz: the mean of its Welch spectrum over
    ``band_hz`` (under the part's low-pass, above drift). The mean, not the median: a bin of a
    short record is a chi-square of few degrees of freedom, whose median lies ~30 % below its
    mean (a 3 s record read 1250 for the simulator's 1500 µg/√Hz)."""
    fs = rec.rate_hz()
    if not rec.n or not math.isfinite(fs) or rec.n < fs:
        return [math.nan] * 3
    # 1 s segments: many averages (a 10 s record: 19), and 1 Hz bins are enough for a floor
    nper = min(rec.n, int(fs))
    f, p = signal.welch(rec.acc, fs=fs, nperseg=nper, axis=0, detrend="linear")
    sel = (f >= band_hz[0]) & (f <= band_hz[1])
    return [float(np.sqrt(np.mean(p[sel, i])) * 1e6) for i in range(3)]


def psd_ug(rec: Record) -> tuple[FloatArray, FloatArray]:
    """(frequencies Hz, the vector noise spectrum µg/√Hz) of a still record, for the figure."""
    fs = rec.rate_hz()
    f, p = signal.welch(rec.acc, fs=fs, nperseg=min(rec.n, int(4 * fs)), axis=0,
                        detrend="linear")
    return f, np.sqrt(p.max(axis=1)) * 1e6


def find_taps(rec: Record, gravity_unit: FloatArray | None = None) -> list[int]:
    """Session times (ns) of the taps a record shows: peaks of the vertical acceleration above
    ``TAP_MIN_G`` (and ten times the record's own spread), at least ``TAP_GAP_S`` apart."""
    if rec.n < 16:
        return []
    x = np.abs(rec.vertical_g(gravity_unit))
    spread = float(np.median(x)) * 1.4826
    thresh = max(TAP_MIN_G / 2, 10 * spread)
    gap = max(1, int(TAP_GAP_S * rec.rate_hz()))
    peaks, _ = signal.find_peaks(x, height=thresh, distance=gap)
    return [int(rec.t_ns[i]) for i in peaks]


def tap_time_ns(rec: Record, near_ns: int, gravity_unit: FloatArray | None = None) -> float:
    """When a tap near ``near_ns`` reached this sensor: the energy centroid of its vertical
    acceleration within ``TAP_WINDOW_S``, on this sensor's own sample times, ns (NaN if the
    sensor saw no pulse there)."""
    w = int(TAP_WINDOW_S * 1e9)
    sel = (rec.t_ns >= near_ns - w) & (rec.t_ns <= near_ns + w)
    if np.count_nonzero(sel) < 8:
        return math.nan
    x = rec.vertical_g(gravity_unit)[sel]
    e = x * x
    if float(np.max(np.abs(x))) < TAP_MIN_G / 2:
        return math.nan
    t = rec.t_ns[sel].astype(np.float64)
    return float(np.sum(t * e) / np.sum(e))


def drive(rec: Record, f_cmd_hz: float) -> tuple[float, complex, float]:
    """(measured frequency Hz, complex amplitude at it in g, harmonic distortion 2nd-5th)."""
    x = rec.vertical_g()
    t = rec.t_s
    f = drive_frequency(x, rec.rate_hz(), fmin_hz=max(0.3, 0.5 * f_cmd_hz))
    h1 = lockin_complex(x, t, f)
    harm = [abs(lockin_complex(x, t, k * f)) for k in range(2, 6) if k * f < rec.rate_hz() / 2]
    thd = math.sqrt(sum(a * a for a in harm)) / abs(h1) if abs(h1) > 0 else math.inf
    return f, h1, thd


def at_frequency(rec: Record, f_hz: float) -> complex:
    """Complex amplitude (g) of the vertical acceleration at ``f_hz``, on the record's own
    sample times from the session clock's zero (so two records' phases compare)."""
    return lockin_complex(rec.vertical_g(), rec.t_ns / 1e9, f_hz)


def runner_lock(plate: Record, f_cmd: float, tolerance_hz: float,
                started_ns: int) -> tuple[float | None, float | None]:
    """The runner's own frequency lock (``protocols/lock.py``) on the plate's record from the
    motor's start: (seconds until it locks, the frequency it locked on), or Nones."""
    lock = FrequencyLock(f_cmd, tolerance_hz, 30.0, started_ns)
    acc = plate.acc.T.astype(np.float32)
    fed, t = 0, lock.deadline_ns
    while plate.n and t <= int(plate.t_ns[-1]):
        upto = int(np.searchsorted(plate.t_ns, t, side="right"))
        if upto > fed:
            lock.add(plate.t_ns[fed:upto], acc[:, fed:upto])
            fed = upto
        step = lock.step(t)
        if step.state == LockState.LOCKED:
            return (t - started_ns) / 1e9, step.measured_hz
        t = lock.deadline_ns
    return None, None
