"""A small synthetic rig for the runner's unit tests: a sine on the plate and seat at the
exciter's frequency, gravity on z, and faults (disconnect) on demand. The end-to-end tests
use the real simulated rig instead."""

from __future__ import annotations

import numpy as np

from daq.clock import SimulatedClock
from daq.stream import PLACEMENTS, Health, SampleBatch, StreamItem

G = 9.80665


class FakeExciter:
    manual = False

    def __init__(self, offset_hz: float = 0.0) -> None:
        self.frequency_hz = 0.0
        self.running = False
        self.offset_hz = offset_hz  # a motor that runs off its setting
        self.log: list[tuple[str, float]] = []

    def set_frequency(self, hz: float) -> None:
        self.frequency_hz = hz
        self.log.append(("set", hz))

    def start(self) -> None:
        self.running = True
        self.log.append(("start", self.frequency_hz))

    def stop(self) -> None:
        if self.running:
            self.log.append(("stop", self.frequency_hz))
        self.running = False


class FakeRig:
    def __init__(self, clock: SimulatedClock, exciter: FakeExciter, rate_hz: float = 200.0,
                 amplitude_mm: float = 3.0) -> None:
        self.clock, self.exciter, self.rate_hz = clock, exciter, rate_hz
        self.amp_m = amplitude_mm / 1000
        self.next_index = dict.fromkeys(PLACEMENTS, 0)
        self.down: set[str] = set()
        self.reconnects: list[str] = []
        self.delivered = 0

    def poll(self) -> list[StreamItem]:
        out: list[StreamItem] = []
        n_now = int(self.clock.now_ns() * 1e-9 * self.rate_hz)
        for p in PLACEMENTS:
            k0 = self.next_index[p]
            if n_now <= k0:
                continue
            self.next_index[p] = n_now
            if p in self.down:
                continue
            k = np.arange(k0, n_now)
            t = k / self.rate_hz
            f = self.exciter.frequency_hz + self.exciter.offset_hz
            a = (2 * np.pi * f) ** 2 * self.amp_m / G * np.sin(2 * np.pi * f * t) \
                if self.exciter.running else np.zeros_like(t)
            z = (1.0 + a + 1e-3 * np.sin(37.0 * t)).astype(np.float32)
            zero = np.zeros_like(z)
            self.delivered += len(k)
            out.append(SampleBatch(p, k0, (t * 1e9).astype(np.int64),
                                   {"ax": zero + np.float32(0.01), "ay": zero, "az": z}))
        return out

    def health(self) -> list[Health]:
        now = self.clock.now_ns()
        return [Health(p, now, self.rate_hz, 0.0 if p in self.down else self.rate_hz,
                       self.next_index[p], 0, 0, 0, p not in self.down) for p in PLACEMENTS]

    def flush(self) -> list[StreamItem]:
        return []

    def reconnect(self, placement: str) -> None:
        self.reconnects.append(placement)
        self.down.discard(placement)
