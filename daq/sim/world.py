"""Physics of the simulated rig: plate, seat, head and the four patch sensors (the drive in
``daq/sim/motor.py``).

Everything is a vectorised function of a placement's sample indices, and deterministic given the
seeds: the same index range gives the same samples whatever the order or size of the requests.
Random parts (sensor noise, seat noise) are drawn in fixed blocks of samples, each block from its
own seeded generator, so that any range can be computed without replaying the ones before it.

Each patch's accelerometer ends in the part's digital low-pass filter (register BANDWIDTH), which
acts on everything it reads: ``measured_g`` is the specific force and the sensor noise through
a 2nd-order Butterworth low-pass (bilinear transform, at the world's sampling rate). The drive is
a sinusoid, so its filtered form is exact: the filter's complex gain at the drive frequency.
Noise is really filtered, block by block: each block is filtered after a warm-up on the end of
the previous seeded block, long enough for the filter to forget its zero start (e^-30), so that a
sample does not depend on how the samples are requested.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from daq.clock import Clock
from daq.dsp.signals import G_M_S2
from daq.sim import faults as rig_faults
from daq.sim.motor import Motor
from daq.stream import HEAD_PLACEMENTS, PLACEMENTS
from daq.wit.units import ACC_FULL_SCALE_G, RAW_FULL_SCALE

#: Head transmissibility: (posture, frequencies Hz) -> complex seat-to-head gain.
Transmissibility = Callable[[str, NDArray[np.float64]], NDArray[np.complex128]]

#: Accelerometer noise density, µg/√Hz: consumer MEMS class (MPU-6050 400, ICM-42688 70,
#: BMI270 160); the WT9011G4K's part is not documented, so a mid value.
NOISE_DENSITY_UG_RTHZ = 150.0
SEAT_NOISE_G = 0.0005  #: rms of the seat's own small mechanical vibration, g
GYRO_NOISE_DPS = 0.05  #: rms gyro noise per sample, deg/s
DRIFT_PPM = 30.0  #: device crystals are drawn within ± this many ppm
#: byte-level faults (the device applies them), artefacts, and the rig faults of daq/sim/faults.py
FAULT_KINDS = ("artefact", "corrupt", "drop", "stall", "disconnect", *rig_faults.RIG_FAULT_KINDS)
_BYTE_FAULTS = ("corrupt", "drop", "stall", "disconnect", *rig_faults.DEVICE_RIG_FAULTS)

#: Bandwidth (Hz) of the simulated part's digital low-pass until a BANDWIDTH write changes it:
#: code 4, the low factory default of WitMotion's parts; it passes the study's 1-5 Hz with
#: |H| > 0.998 (the same on every patch, so ratios are untouched) and leaves 0.72 mg rms of noise.
DEFAULT_BANDWIDTH_HZ = 21.0

_BLOCK = 16384  #: samples per seeded noise block
_TEMP_C = {"forehead": 33.0, "backhead": 33.5, "seat": 27.0, "plate": 24.0}


@functools.lru_cache(maxsize=64)
def lowpass_sos(bandwidth_hz: float, rate_hz: float) -> NDArray[np.float64] | None:
    """The part's digital low-pass as scipy second-order sections, or None at or above Nyquist.

    A 2nd-order Butterworth at ``bandwidth_hz`` (-3 dB, Hz) for samples at ``rate_hz`` (Hz).
    """
    if not bandwidth_hz < 0.49 * rate_hz:
        return None  # the band already ends at Nyquist: the filter passes everything it sees
    sos: NDArray[np.float64] = signal.butter(2, bandwidth_hz, fs=rate_hz, output="sos")
    return sos


def lowpass_gain(bandwidth_hz: float, rate_hz: float,
                 freqs_hz: NDArray[np.float64]) -> NDArray[np.complex128]:
    """Complex gain of the part's low-pass (``lowpass_sos``) at ``freqs_hz``."""
    f = np.asarray(freqs_hz, dtype=np.float64)
    if lowpass_sos(bandwidth_hz, rate_hz) is None:
        return np.ones(f.shape, dtype=np.complex128)
    out = np.array([_lowpass_gain_at(bandwidth_hz, rate_hz, x) for x in f.ravel().tolist()],
                   dtype=np.complex128)
    return out.reshape(f.shape)


@functools.lru_cache(maxsize=4096)
def _lowpass_gain_at(bandwidth_hz: float, rate_hz: float, freq_hz: float) -> complex:
    """``lowpass_gain`` at one frequency (each frequency's gain is computed on its own, so
    one at a time is the same value): the few drive frequencies of a study, once each."""
    _, h = signal.sosfreqz(lowpass_sos(bandwidth_hz, rate_hz), worN=[freq_hz], fs=rate_hz)
    return complex(np.asarray(h).ravel()[0])


def _warmup(bandwidth_hz: float, rate_hz: float) -> int:
    """Samples for the filter's start-up transient to decay by e^-30 (pole decay rate zeta wc)."""
    return min(_BLOCK, math.ceil(30 * rate_hz / (2 * math.pi * bandwidth_hz * math.sqrt(0.5))))


@functools.lru_cache(maxsize=64)
def lowpass_noise_gain(bandwidth_hz: float, rate_hz: float) -> float:
    """rms out of the low-pass for unit-rms white noise in: sqrt of the impulse response energy."""
    sos = lowpass_sos(bandwidth_hz, rate_hz)
    if sos is None:
        return 1.0
    x = np.zeros(4 * _warmup(bandwidth_hz, rate_hz))
    x[0] = 1.0
    return math.sqrt(float(np.sum(signal.sosfilt(sos, x) ** 2)))


def _flat(posture: str, freqs_hz: NDArray[np.float64]) -> NDArray[np.complex128]:
    return np.ones(np.shape(freqs_hz), dtype=np.complex128)


@dataclass
class InjectedFault:
    """A fault injected at one placement from ``t_ns`` (session clock, ns)."""

    kind: str
    placement: str
    t_ns: int
    params: dict[str, Any] = field(default_factory=dict)


def _random_rotation(rng: np.random.Generator) -> NDArray[np.float64]:
    """Uniformly random rotation matrix (patch frame -> world frame)."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


class SimWorld:
    """The simulated rig: plate, rigid seat, a subject's head, four patch sensors.

    ``transmissibility(posture, freqs_hz)`` is the complex seat-to-head gain, injected so that
    ``daq`` needs no model of its own. Sample ``k`` of a placement is taken at
    ``sample_times_ns(placement, k)``: each patch runs on its own slightly-off crystal.
    """

    def __init__(self, clock: Clock, transmissibility: Transmissibility | None = None,
                 subject_seed: int | None = None, rate_hz: float = 1600.0,
                 seed: int = 0) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate must be positive, got {rate_hz}")
        self.clock = clock
        self.transmissibility: Transmissibility = transmissibility or _flat
        self.subject_seed = subject_seed
        self.rate_hz = float(rate_hz)
        self.seed = int(seed)
        self.start_ns = clock.now_ns()
        self.motor = Motor(clock)
        self.noise_density_ug_rthz = NOISE_DENSITY_UG_RTHZ
        #: per-sample rms of sensor noise over the Nyquist band, before the part's filter, g
        self.noise_rms_unfiltered_g = NOISE_DENSITY_UG_RTHZ * 1e-6 * math.sqrt(self.rate_hz / 2)
        # Filter bandwidth history per placement: (from time ns, bandwidth Hz).
        self._bw_t: dict[str, list[int]] = {p: [self.start_ns] for p in PLACEMENTS}
        self._bw: dict[str, list[float]] = {p: [DEFAULT_BANDWIDTH_HZ] for p in PLACEMENTS}
        self._subject: dict[str, str] = {}
        self._posture_t: list[int] = [self.start_ns]
        self._posture: list[str] = ["a0"]
        self._gain_cache: dict[tuple[str, float], complex] = {}
        self.faults: list[InjectedFault] = []
        self._changes = 0
        self._artefacts: dict[str, list[tuple[int, int, float, NDArray[np.float64]]]] = {
            p: [] for p in PLACEMENTS}
        self._noise_cache: dict[tuple[str, int], NDArray[np.float32]] = {}

        self.rotation: dict[str, NDArray[np.float64]] = {}
        self.drift_ppm: dict[str, float] = {}
        self.offset_ns: dict[str, int] = {}
        for i, p in enumerate(PLACEMENTS):
            rng = np.random.default_rng([self.seed, 1, i])
            self.rotation[p] = _random_rotation(rng)
            self.drift_ppm[p] = float(rng.uniform(-DRIFT_PPM, DRIFT_PPM))
            self.offset_ns[p] = int(rng.uniform(0, 1e9 / self.rate_hz))
        # Nodding: forehead = COM + nod, backhead = COM - nod, nod = ratio x COM lagged by phase.
        if subject_seed is None:
            self.nod_ratio, self.nod_phase_rad = 0.10, 0.35
        else:
            srng = np.random.default_rng([int(subject_seed), 2])
            self.nod_ratio = float(srng.uniform(0.06, 0.16))
            self.nod_phase_rad = float(srng.uniform(0.1, 0.6))

    # --- subject, posture, faults -------------------------------------------------------------

    def describe_subject(self, d: dict[str, str]) -> None:
        """Store the true subject parameters (returned by ``truth()``)."""
        self._subject = {str(k): str(v) for k, v in d.items()}

    @property
    def version(self) -> int:
        """Grows with every change of motor, posture or faults (devices generate ahead)."""
        return self._changes + self.motor.changes

    @property
    def posture(self) -> str:
        """Posture the subject holds now."""
        return self._posture[-1]

    def set_posture(self, name: str) -> None:
        """The subject takes posture ``name`` (a0...a7) from now on."""
        t = self.clock.now_ns()
        self._changes += 1
        if t == self._posture_t[-1]:
            self._posture[-1] = name
        else:
            self._posture_t.append(t)
            self._posture.append(name)

    def inject(self, kind: str, placement: str, **kw: Any) -> InjectedFault:
        """Inject a fault at ``placement`` from now (or ``at_s`` seconds from now).

        Kinds and keywords: ``artefact`` (duration_s=0.4, amplitude_g=1.5), ``corrupt``
        (frames=5: one byte damaged in each), ``drop`` (frames=16 not sent), ``stall``
        (duration_s=2.0 without output; those samples are lost), ``disconnect``
        (duration_s=None: for good), and the rig faults of ``daq/sim/faults.py``.
        """
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {kind!r}; choose from {', '.join(FAULT_KINDS)}")
        if placement not in PLACEMENTS:
            raise ValueError(f"unknown placement {placement!r}")
        at_s = float(kw.pop("at_s", 0.0))
        fault = InjectedFault(kind, placement, self.clock.now_ns() + round(at_s * 1e9), dict(kw))
        if kind == "artefact":
            rng = np.random.default_rng([self.seed, 3, len(self._artefacts[placement])])
            direction = rng.normal(size=3)
            self._artefacts[placement].append((
                fault.t_ns, round(float(kw.get("duration_s", 0.4)) * 1e9),
                float(kw.get("amplitude_g", 1.5)), direction / np.linalg.norm(direction)))
        if kind == "upside_down":
            self.rotation[placement] = rig_faults.turned_over(self.rotation[placement])
        self.faults.append(fault)
        self._changes += 1
        return fault

    def set_bandwidth(self, placement: str, bandwidth_hz: float) -> None:
        """Set the digital low-pass bandwidth (Hz) of ``placement``'s accelerometer from now on.

        Samples taken before keep the bandwidth they were taken with. The filter's transient at
        the switch is not modelled: each sample is the steady output of the filter in force.
        """
        if placement not in PLACEMENTS:
            raise ValueError(f"unknown placement {placement!r}")
        if not (bandwidth_hz > 0 and math.isfinite(bandwidth_hz)):
            raise ValueError(f"bandwidth must be positive, got {bandwidth_hz}")
        if float(bandwidth_hz) == self._bw[placement][-1]:
            return
        t = self.clock.now_ns()
        self._changes += 1
        if t == self._bw_t[placement][-1]:
            self._bw[placement][-1] = float(bandwidth_hz)
        else:
            self._bw_t[placement].append(t)
            self._bw[placement].append(float(bandwidth_hz))

    def bandwidth_hz(self, placement: str) -> float:
        """Bandwidth (Hz) of ``placement``'s accelerometer low-pass now."""
        return self._bw[placement][-1]

    def noise_rms_g(self, placement: str) -> float:
        """Per-sample rms (g) of ``placement``'s sensor noise through its low-pass now."""
        return self.noise_rms_unfiltered_g * lowpass_noise_gain(self.bandwidth_hz(placement),
                                                                self.rate_hz)

    def faults_at(self, placement: str) -> list[InjectedFault]:
        """Byte-level faults (not artefacts) injected at ``placement``."""
        return [f for f in self.faults if f.placement == placement and f.kind in _BYTE_FAULTS]

    def truth(self) -> dict[str, str]:
        """Everything needed to validate an analysis against what was simulated."""
        t: dict[str, str] = {f"subject.{k}": v for k, v in self._subject.items()}
        t.update({
            "seed": str(self.seed),
            "subject_seed": "nominal" if self.subject_seed is None else str(self.subject_seed),
            "rate_hz": repr(self.rate_hz),
            "plate_amplitude_m": repr(self.motor.amplitude_m),
            "exciter_ramp_s": repr(self.motor.ramp_s),
            "noise_density_ug_rthz": repr(self.noise_density_ug_rthz),
            "noise_rms_unfiltered_g": repr(self.noise_rms_unfiltered_g),
            "filter": "2nd-order Butterworth low-pass (bilinear) at bandwidth_hz",
            "seat_noise_g": repr(SEAT_NOISE_G),
            "nod_ratio": repr(self.nod_ratio),
            "nod_phase_rad": repr(self.nod_phase_rad),
        })
        for p in PLACEMENTS:
            t[f"orientation.{p}"] = " ".join(f"{v:.6f}" for v in self.rotation[p].ravel())
            t[f"gravity_in_patch.{p}"] = " ".join(f"{v:.6f}" for v in self.rotation[p][2])
            t[f"drift_ppm.{p}"] = f"{self.drift_ppm[p]:.3f}"
            t[f"bandwidth_hz.{p}"] = repr(self.bandwidth_hz(p))
            t[f"noise_rms_g.{p}"] = repr(self.noise_rms_g(p))
        # One figure for reports: the noisiest patch's (all patches agree unless reconfigured).
        worst = max(PLACEMENTS, key=self.noise_rms_g)
        t["bandwidth_hz"] = repr(self.bandwidth_hz(worst))
        t["noise_rms_g"] = repr(self.noise_rms_g(worst))
        return t

    # --- time base ----------------------------------------------------------------------------

    def period_ns(self, placement: str) -> float:
        """Sample period of a placement's crystal, ns."""
        return 1e9 / (self.rate_hz * (1 + self.drift_ppm[placement] * 1e-6))

    def sample_times_ns(self, placement: str, k: NDArray[np.int64]) -> NDArray[np.int64]:
        """Session-clock time (ns) at which sample ``k`` of ``placement`` is taken."""
        base = self.start_ns + self.offset_ns[placement]
        return base + np.round(np.asarray(k, dtype=np.float64)
                               * self.period_ns(placement)).astype(np.int64)

    def index_at(self, placement: str, t_ns: int) -> int:
        """Number of samples of ``placement`` taken at or before ``t_ns``."""
        base = self.start_ns + self.offset_ns[placement]
        k = math.floor((t_ns - base) / self.period_ns(placement)) + 1
        return max(k, 0)

    # --- physics ------------------------------------------------------------------------------

    def _gains(self, seg: NDArray[np.intp], t_ns: NDArray[np.int64]
               ) -> tuple[NDArray[np.complex128], NDArray[np.intp], NDArray[np.int64]]:
        """The head's gain per (segment, posture) of the samples: (gains, each sample's
        index into them, each gain's segment)."""
        pt = np.asarray(self._posture_t, dtype=np.int64)
        pi = np.clip(np.searchsorted(pt, t_ns, side="right") - 1, 0, len(pt) - 1)
        freqs = self.motor.segment_frequencies_hz()
        n_post = len(self._posture)
        combo = seg.astype(np.int64) * n_post + pi
        if len(combo) and combo[0] == combo[-1]:  # both indices grow with t: one combination
            uniq, inv = combo[:1], np.zeros(len(combo), dtype=np.intp)
        else:
            uniq, inv = np.unique(combo, return_inverse=True)
        table = np.empty(len(uniq), dtype=np.complex128)
        for j, c in enumerate(uniq):
            f = float(freqs[c // n_post])
            posture = self._posture[int(c % n_post)]
            key = (posture, f)
            if key not in self._gain_cache:
                g = self.transmissibility(posture, np.array([f]))
                self._gain_cache[key] = complex(np.asarray(g).ravel()[0])
            table[j] = self._gain_cache[key]
        return table, inv.ravel(), uniq // n_post

    def vertical_motion_g(self, placement: str, k: NDArray[np.int64]) -> NDArray[np.float64]:
        """Vertical acceleration (g, world frame, gravity excluded) of ``placement`` at samples k.

        Noise-free apart from the seat's own small vibration.
        """
        k = np.asarray(k, dtype=np.int64)
        t = self.sample_times_ns(placement, k)
        if placement == "seat":
            return self.vertical_at_g("seat", t) + SEAT_NOISE_G * self._noise(
                placement, k, 1, 4)[:, 0]
        return self.vertical_at_g(placement, t)

    def vertical_at_g(self, placement: str, t_ns: NDArray[np.int64],
                      *, part: str = "total") -> NDArray[np.float64]:
        """Noise-free vertical acceleration (g) of a body point at times ``t_ns`` (session ns).

        ``placement`` is a patch, or ``head`` for the head's centre of mass. For the head
        patches ``part`` may be ``com`` or ``nod``: the nodding component is added to the
        centre-of-mass motion at the forehead and subtracted at the back of the head.
        """
        return self._vertical(placement, np.asarray(t_ns, dtype=np.int64), part, None)

    def _vertical(self, placement: str, t: NDArray[np.int64], part: str,
                  bandwidth_hz: float | None) -> NDArray[np.float64]:
        """``vertical_at_g``, through the sensor low-pass at ``bandwidth_hz`` unless None.

        The envelope ramps over seconds, so applying the filter's steady-state gain at the
        drive frequency is exact to far below the noise.
        """
        seg, phase = self.motor.segments(t)
        # Per-segment quantities are computed on the segments of these samples alone, then
        # gathered: the same values as computing them per sample.
        lo = int(seg.min()) if len(seg) else 0
        local = seg - lo
        freqs = self.motor.segment_frequencies_hz()[lo:int(seg.max()) + 1 if len(seg) else 0]
        f = freqs[local]
        amp_g = -((2 * np.pi * f) ** 2) * self.motor.amplitude_m * self.motor.envelope(t)
        amp_g /= G_M_S2
        if bandwidth_hz is None:
            sensor: NDArray[np.complex128] | None = None
        else:
            sensor = lowpass_gain(bandwidth_hz, self.rate_hz, freqs)
        if placement == "seat" and self.faults:
            amp_g, phase = rig_faults.seat_follows(self.faults, t, amp_g, phase)
        if placement in ("plate", "seat"):
            if sensor is None:
                return amp_g * np.sin(phase)
            return amp_g * np.abs(sensor)[local] * np.sin(phase + np.angle(sensor)[local])
        if placement not in (*HEAD_PLACEMENTS, "head"):
            raise ValueError(f"unknown placement {placement!r}")
        table, inv, table_seg = self._gains(seg, t)
        if sensor is not None:
            table = table * sensor[table_seg - lo]
        mag, arg = np.abs(table)[inv], np.angle(table)[inv]
        com = mag * amp_g * np.sin(phase + arg)
        if placement == "head" or part == "com":
            return com
        nod = self.nod_ratio * mag * amp_g * np.sin(phase + arg - self.nod_phase_rad)
        if part == "nod":
            return nod
        return com + nod if placement == "forehead" else com - nod

    def _white_block(self, placement: str, stream: int, ncols: int,
                     b: int) -> NDArray[np.float32]:
        """Seeded unit white noise of block ``b`` (-1: the warm-up before block 0)."""
        key = (f"{placement}/{stream}", b)
        arr = self._noise_cache.get(key)
        if arr is None:
            if len(self._noise_cache) > 128:
                self._noise_cache.clear()
            pidx = PLACEMENTS.index(placement)
            rng = np.random.default_rng([self.seed, stream, pidx, b if b >= 0 else 1 << 40])
            arr = rng.standard_normal((_BLOCK, ncols), dtype=np.float32)
            self._noise_cache[key] = arr
        return arr

    def _noise_block(self, placement: str, stream: int, ncols: int, b: int,
                     bandwidth_hz: float | None) -> NDArray[np.float32]:
        """Block ``b`` of white noise, or of it through the low-pass at ``bandwidth_hz``."""
        sos = None if bandwidth_hz is None else lowpass_sos(bandwidth_hz, self.rate_hz)
        if sos is None or bandwidth_hz is None:
            return self._white_block(placement, stream, ncols, b)
        key = (f"{placement}/{stream}/{bandwidth_hz!r}", b)
        arr = self._noise_cache.get(key)
        if arr is None:
            n_warm = _warmup(bandwidth_hz, self.rate_hz)
            x = np.concatenate((self._white_block(placement, stream, ncols, b - 1)[-n_warm:],
                                self._white_block(placement, stream, ncols, b)))
            arr = signal.sosfilt(sos, x.astype(np.float64), axis=0)[n_warm:].astype(np.float32)
            if len(self._noise_cache) > 128:
                self._noise_cache.clear()
            self._noise_cache[key] = arr
        return arr

    def _noise(self, placement: str, k: NDArray[np.int64], ncols: int,
               stream: int, bandwidth_hz: float | None = None) -> NDArray[np.float64]:
        """White noise (n, ncols) of unit variance for samples k, through the low-pass at
        ``bandwidth_hz`` (Hz) unless None: the same for a k whatever asks."""
        out = np.empty((len(k), ncols))
        if len(k) == 0:
            return out
        order = None if np.all(k[1:] >= k[:-1]) else np.argsort(k, kind="stable")
        ks = k if order is None else k[order]
        blocks = ks // _BLOCK
        # ks is sorted, so each block's samples are one contiguous run.
        edges = np.flatnonzero(np.diff(blocks)) + 1
        starts = np.concatenate(([0], edges))
        ends = np.concatenate((edges, [len(ks)]))
        dest = out if order is None else np.empty_like(out)
        for a, e in zip(starts.tolist(), ends.tolist(), strict=True):
            b = int(blocks[a])
            arr = self._noise_block(placement, stream, ncols, b, bandwidth_hz)
            lo = int(ks[a]) - b * _BLOCK
            if int(ks[e - 1]) - int(ks[a]) == e - a - 1:  # consecutive: a slice, not a gather
                dest[a:e] = arr[lo:lo + e - a, :ncols]
            else:
                dest[a:e] = arr[ks[a:e] - b * _BLOCK, :ncols]
        if order is not None:
            out[order] = dest
        return out

    def specific_force_g(self, placement: str, k: NDArray[np.int64]) -> NDArray[np.float64]:
        """What an ideal accelerometer in the patch frame reads (g, (n, 3)): motion + gravity.

        Includes movement artefacts, excludes sensor noise.
        """
        return self._force(placement, np.asarray(k, dtype=np.int64), None)

    def _force(self, placement: str, k: NDArray[np.int64],
               bandwidth_hz: float | None) -> NDArray[np.float64]:
        """``specific_force_g``, through the low-pass at ``bandwidth_hz`` (Hz) unless None.

        Gravity is DC (gain 1); artefacts are added unfiltered, as their content (~7 Hz) is
        within the bandwidths a study uses.
        """
        world = np.zeros((len(k), 3))
        t = self.sample_times_ns(placement, k)
        world[:, 2] = 1.0 + self._vertical(placement, t, "total", bandwidth_hz)
        if self.faults:  # taps, a loose patch
            world[:, 2] = rig_faults.vertical_g(self.faults, placement, t, world[:, 2])
        if placement == "seat":
            world[:, 2] += SEAT_NOISE_G * self._noise(placement, k, 1, 4, bandwidth_hz)[:, 0]
        arts = self._artefacts[placement]
        if arts:
            for t0, dur, amp, direction in arts:
                tau = (t - t0) / dur
                inside = (tau >= 0) & (tau < 1)
                if inside.any():
                    bump = amp * np.sin(np.pi * tau[inside]) ** 2 * np.sin(6 * np.pi * tau[inside])
                    world[inside] += bump[:, None] * direction[None, :]
        # Rows are world vectors; the patch reads R^T v, i.e. v @ R.
        return world @ self.rotation[placement]

    def measured_g(self, placement: str, k: NDArray[np.int64]) -> NDArray[np.float64]:
        """Specific force plus sensor noise through the part's low-pass, g (n, 3), before
        quantisation. Each sample is filtered at the bandwidth in force when it was taken."""
        k = np.asarray(k, dtype=np.int64)
        out = np.empty((len(k), 3))
        bw_t = np.asarray(self._bw_t[placement], dtype=np.int64)
        if len(bw_t) == 1:  # one bandwidth all along: no selection
            bw = self._bw[placement][0]
            out[:] = self._force(placement, k, bw)
            out += self._sensor_noise(placement, k, bw)
            return out
        which = np.clip(np.searchsorted(bw_t, self.sample_times_ns(placement, k),
                                        side="right") - 1, 0, len(bw_t) - 1)
        for j in np.unique(which).tolist():
            sel = which == j
            bw = self._bw[placement][j]
            ks = k[sel]
            out[sel] = self._force(placement, ks, bw) + self._sensor_noise(placement, ks, bw)
        return out

    def _sensor_noise(self, placement: str, k: NDArray[np.int64],
                      bandwidth_hz: float) -> NDArray[np.float64]:
        """The part's own noise at samples k through its low-pass, g (n, 3); an injected
        noise fault scales it."""
        noise = self.noise_rms_unfiltered_g * self._noise(placement, k, 3, 5, bandwidth_hz)
        if self.faults:
            factor = rig_faults.noise_factor(self.faults, placement,
                                             self.sample_times_ns(placement, k))
            noise = noise * (np.reshape(factor, (-1, 1)) if np.ndim(factor) else factor)
        return np.asarray(noise, dtype=np.float64)

    def acc_counts(self, placement: str, k: NDArray[np.int64]) -> NDArray[np.int16]:
        """Accelerometer output in int16 counts (±16 g full scale), (n, 3)."""
        return quantise_g(self.measured_g(placement, k))

    def gyro_dps(self, placement: str, k: NDArray[np.int64]) -> NDArray[np.float64]:
        """Angular rate (deg/s, (n, 3)): the patches hardly rotate, so mostly noise."""
        k = np.asarray(k, dtype=np.int64)
        return GYRO_NOISE_DPS * self._noise(placement, k, 3, 6)

    def angles_deg(self, placement: str) -> tuple[float, float, float]:
        """Roll, pitch, yaw (deg) of the patch, from its mounting orientation."""
        r = self.rotation[placement]
        gx, gy, gz = r[2]
        roll = math.degrees(math.atan2(gy, gz))
        pitch = math.degrees(math.atan2(-gx, math.hypot(gy, gz)))
        yaw = math.degrees(math.atan2(r[1, 0], r[0, 0]))
        return roll, pitch, yaw

    def temperature_c(self, placement: str) -> float:
        """Chip temperature of a patch, °C."""
        return _TEMP_C.get(placement, 25.0)


def quantise_g(a_g: NDArray[np.float64]) -> NDArray[np.int16]:
    """g -> int16 counts at ±16 g full scale, saturating like the part."""
    c = np.rint(a_g * (RAW_FULL_SCALE / ACC_FULL_SCALE_G))
    return np.clip(c, -32768, 32767).astype(np.int16)
