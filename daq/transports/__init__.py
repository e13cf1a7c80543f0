"""Transports chosen by URL, as pyserial does: one test suite runs on a real or a fake port.

``serial:///dev/ttyUSB0?baud=921600``, ``ble://AA:BB:CC:DD:EE:FF``,
``replay://capture.bin`` or ``replay://session.mcap?placement=seat``, ``sim://PLACEMENT``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from daq.clock import Clock
from daq.transports.base import Read, Transport, TransportError

if TYPE_CHECKING:
    from daq.sim import SimWorld

__all__ = ["SCHEMES", "Read", "Transport", "TransportError", "open_transport"]

SCHEMES = ("serial", "ble", "replay", "sim")


def open_transport(
    url: str, clock: Clock, *, world: SimWorld | None = None, **options: Any
) -> Transport:
    """Open the transport named by ``url``; ``world`` is required for ``sim://``.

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
        if world is None:
            raise TransportError(f"{url}: a sim:// sensor needs the simulated rig (use --rig sim)")
        from daq.transports.sim import SimTransport

        transport: Transport = SimTransport(url, clock, world=world, **options)
        return transport
    raise TransportError(
        f"{url}: unknown scheme {scheme!r}; expected one of {', '.join(SCHEMES)}"
    )
