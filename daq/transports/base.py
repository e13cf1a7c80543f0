"""The transport interface: bytes in, bytes out, each read stamped with the session clock.

A transport knows nothing about WIT frames; it only moves bytes and records, per read or
notification, the session-clock time at which they arrived (``daq.clock``). Decoding and
timing happen above it, in ``daq.sensor.Sensor`` and ``daq.sample_times.SampleTimeModel``.
"""

from __future__ import annotations

import queue
from abc import ABC, abstractmethod
from typing import Protocol

from daq.clock import Clock

#: One read: (session-clock receive time in ns, the bytes exactly as delivered).
Read = tuple[int, bytes]


class TransportError(Exception):
    """A transport could not be opened or used; the message says why in plain words."""


class Transport(ABC):
    """Base of every transport (``serial://``, ``ble://``, ``replay://``, ``sim://``)."""

    url: str
    clock: Clock

    def __init__(self, url: str, clock: Clock) -> None:
        self.url = url
        self.clock = clock

    @property
    @abstractmethod
    def connected(self) -> bool:
        """True while bytes can flow."""

    @abstractmethod
    def read(self, timeout_s: float) -> list[Read]:
        """Every read that arrived since the last call, waiting up to ``timeout_s`` for one."""

    @abstractmethod
    def write(self, data: bytes) -> None:
        """Send ``data`` (a command) to the device."""

    @abstractmethod
    def close(self) -> None:
        """Release the port or connection; idempotent."""

    @property
    def baud(self) -> int | None:
        """The host side's baud rate, or None for a link without one (BLE, replay)."""
        return None

    @property
    def device_id(self) -> str | None:
        """The device's id when the link knows it without asking (a simulated device), else
        None: a real sensor's id is read from its registers (``daq.wit.device``)."""
        return None

    def reopen(self) -> None:
        """Close and open again (after a disconnect). Raises ``TransportError`` on failure."""
        raise TransportError(f"{self.url}: this transport cannot be reopened")

    def set_baud(self, baud: int) -> None:
        """Change the host-side baud rate (serial only)."""
        raise TransportError(f"{self.url}: this transport has no baud rate")

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SimulatedPorts(Protocol):
    """What opens ``sim://`` URLs: the simulator (``daq.sim.Simulator``), given by the CLI's
    wiring, so that nothing here imports the simulation."""

    def open(self, url: str, clock: Clock) -> Transport:
        """A transport on the simulated device that ``url`` names."""
        ...


def drain(q: queue.Queue[Read], timeout_s: float) -> list[Read]:
    """Wait up to ``timeout_s`` for the first queued read, then take all queued reads."""
    out: list[Read] = []
    try:
        out.append(q.get(timeout=timeout_s) if timeout_s > 0 else q.get_nowait())
    except queue.Empty:
        return out
    while True:
        try:
            out.append(q.get_nowait())
        except queue.Empty:
            return out
