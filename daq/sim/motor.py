"""The simulated rig's motor: the plate's sinusoidal displacement, ramped on start and stop.

Its phase and envelope are functions of the session clock, so the world can evaluate the
drive at any sample's time (``segments``, ``envelope``) without replaying what came before.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from daq.clock import Clock

PLATE_AMPLITUDE_M = 0.003  #: plate displacement amplitude of the study, m
RAMP_S = 1.5  #: motor start-up and run-down time, s


class Motor:
    """The motor driving the plate: sinusoidal displacement, ramped on start and stop.

    The phase is continuous across frequency changes and the envelope ramps linearly over
    ``ramp_s`` from wherever it is, so a stop during the start-up ramp runs down smoothly.
    """

    def __init__(self, clock: Clock, ramp_s: float = RAMP_S,
                 amplitude_m: float = PLATE_AMPLITUDE_M) -> None:
        self._clock = clock
        self.ramp_s = ramp_s
        self.amplitude_m = amplitude_m
        t0 = clock.now_ns()
        # Frequency segments: start time ns, frequency Hz, phase (rad) at the start.
        self._seg_t: list[int] = [t0]
        self._seg_f: list[float] = [1.0]
        self._seg_ph: list[float] = [0.0]
        # Envelope breakpoints (time ns, envelope 0..1), linear in between.
        self._env_t: list[int] = [t0]
        self._env_v: list[float] = [0.0]
        self._running = False
        #: bumped on every change, so that output computed ahead can be recomputed
        self.changes = 0

    @property
    def frequency_hz(self) -> float:
        """Frequency the motor is set to, Hz."""
        return self._seg_f[-1]

    @property
    def running(self) -> bool:
        """True between ``start()`` and ``stop()``."""
        return self._running

    def set_frequency(self, hz: float) -> None:
        """Set the drive frequency (Hz) from now on, phase continuous."""
        if not (hz > 0 and math.isfinite(hz)):
            raise ValueError(f"motor frequency must be positive, got {hz}")
        t = self._clock.now_ns()
        self.changes += 1
        ph = self._seg_ph[-1] + 2 * math.pi * self._seg_f[-1] * (t - self._seg_t[-1]) * 1e-9
        if t == self._seg_t[-1]:
            self._seg_f[-1] = float(hz)
        else:
            self._seg_t.append(t)
            self._seg_f.append(float(hz))
            self._seg_ph.append(math.fmod(ph, 2 * math.pi))

    def start(self) -> None:
        """Start the motor: the amplitude ramps up over ``ramp_s``."""
        self._ramp_to(1.0)
        self._running = True

    def stop(self) -> None:
        """Stop the motor: the amplitude ramps down over ``ramp_s``."""
        self._ramp_to(0.0)
        self._running = False

    def _ramp_to(self, target: float) -> None:
        t = self._clock.now_ns()
        self.changes += 1
        now_v = float(self.envelope(np.array([t], dtype=np.int64))[0])
        while self._env_t and self._env_t[-1] >= t:
            self._env_t.pop()
            self._env_v.pop()
        self._env_t.append(t)
        self._env_v.append(now_v)
        self._env_t.append(t + round(abs(target - now_v) * self.ramp_s * 1e9) + 1)
        self._env_v.append(target)

    def envelope(self, t_ns: NDArray[np.int64]) -> NDArray[np.float64]:
        """Amplitude envelope (0..1) at times ``t_ns``."""
        t0 = self._env_t[0]
        return np.interp((t_ns - t0).astype(np.float64),
                         np.asarray(self._env_t, dtype=np.float64) - t0,
                         np.asarray(self._env_v, dtype=np.float64))

    def segments(self, t_ns: NDArray[np.int64]) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """Frequency segment index and drive phase (rad) at times ``t_ns``."""
        seg_t = np.asarray(self._seg_t, dtype=np.int64)
        i = np.searchsorted(seg_t, t_ns, side="right") - 1
        i = np.clip(i, 0, len(seg_t) - 1)
        f = np.asarray(self._seg_f)[i]
        phase = np.asarray(self._seg_ph)[i] + 2 * np.pi * f * ((t_ns - seg_t[i]) * 1e-9)
        return i, phase

    def segment_frequencies_hz(self) -> NDArray[np.float64]:
        """Frequency of every segment so far, Hz."""
        return np.asarray(self._seg_f, dtype=np.float64)
