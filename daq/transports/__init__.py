"""Transports chosen by URL, as pyserial does: one test suite runs on a real or a fake port.

``serial:///dev/ttyUSB0?baud=921600``, ``ble://AA:BB:CC:DD:EE:FF``,
``replay://capture.bin`` or ``replay://session.mcap?placement=seat``, and ``sim://PLACEMENT``
opened by the simulator the caller gives (``daq.sim.Simulator``).
"""

from __future__ import annotations

from typing import Any

from daq.clock import Clock
from daq.transports.base import Read, SimulatedPorts, Transport, TransportError

__all__ = ["SCHEMES", "Read", "SimulatedPorts", "Transport", "TransportError", "open_transport"]

SCHEMES = ("serial", "ble", "replay", "sim")


def open_transport(
    url: str, clock: Clock, *, sim: SimulatedPorts | None = None, **options: Any
) -> Transport:
    """Open the transport named by ``url``; ``sim`` (the simulator) opens ``sim://`` URLs.

    Raises ``TransportError`` with a one-line reason for a malformed URL, an unknown
    scheme, or a device that cannot be opened. ``options`` go to the transport class
    (e.g. ``client_factory`` for BLE tests).
    """
    scheme, sep, rest = url.partition("://")
    if not sep or not rest:
        raise TransportError(
            f"{url!r} is not a transport URL; expected one of "
            + ", ".join(f"{s}://..." for s in SCHEMES)
        )
    if scheme == "serial":
        from daq.transports.serial import SerialTransport

        return SerialTransport(url, clock, **options)
    if scheme == "ble":
        from daq.transports.ble import BleTransport

        return BleTransport(url, clock, **options)
    if scheme == "replay":
        from daq.transports.replay import ReplayTransport

        return ReplayTransport(url, clock)
    if scheme == "sim":
        if sim is None:
            raise TransportError(f"{url}: a sim:// sensor needs the simulated rig (use --rig sim)")
        return sim.open(url, clock)
    raise TransportError(
        f"{url}: unknown scheme {scheme!r}; expected one of {', '.join(SCHEMES)}"
    )
