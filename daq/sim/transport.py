"""The simulator (a ``SimWorld`` and its devices) and its ``sim://PLACEMENT`` transport.

``Simulator`` owns the simulated WT9011G4Ks, one per placement, made on first use: a probe and
the rig opening the same URL share the device, as on a real rig. The world is physics only.

URL options: ``sim://seat?framing=packet`` (20-byte packets), ``baud=...`` (the host side's
speed; a mismatch with the device's baud gives garbage, as on a real port).
"""

from __future__ import annotations

from urllib.parse import parse_qs, urlsplit

from daq.clock import Clock
from daq.sim.device import SimDevice, garbage
from daq.sim.world import SimWorld
from daq.stream import PLACEMENTS
from daq.transports.base import Read, Transport, TransportError

#: A host read returns at most this many bytes (a typical USB-serial driver buffer).
MAX_READ_BYTES = 4096


class Simulator:
    """The simulated rig: a world (physics) and the devices on it, one per placement.

    ``open(url, clock)`` opens a ``sim://`` URL (``daq.transports.open_transport`` calls it
    for a rig that is given this simulator).
    """

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self.devices: dict[str, SimDevice] = {}

    def device(self, placement: str, framing: str = "standard") -> SimDevice:
        """The device at ``placement``, made on first use (shared by every opener)."""
        dev = self.devices.get(placement)
        if dev is None:
            dev = self.devices[placement] = SimDevice(self.world, placement, framing=framing)
        return dev

    def open(self, url: str, clock: Clock) -> Transport:
        """A ``sim://PLACEMENT`` transport on this simulator's device there."""
        return SimTransport(url, clock, sim=self)


class SimTransport(Transport):
    """Reads the device output due up to ``clock.now_ns()``; writes go to its commands."""

    def __init__(self, url: str, clock: Clock, *, sim: Simulator) -> None:
        super().__init__(url, clock)
        parts = urlsplit(url)
        placement = parts.netloc or parts.path.strip("/")
        if placement not in PLACEMENTS:
            raise TransportError(
                f"{url}: unknown placement {placement!r}; expected one of {', '.join(PLACEMENTS)}")
        query = {k: v[-1] for k, v in parse_qs(parts.query).items()}
        unknown = set(query) - {"framing", "baud"}
        if unknown:
            raise TransportError(f"{url}: unknown option {sorted(unknown)[0]!r}")
        framing = query.get("framing", "standard")
        if framing not in ("standard", "packet"):
            raise TransportError(f"{url}: framing must be standard or packet, not {framing!r}")
        self.placement = placement
        self.device = sim.device(placement, framing)
        try:
            self.host_baud: int | None = int(query["baud"]) if "baud" in query else None
        except ValueError:
            raise TransportError(f"{url}: baud must be a number") from None
        self._closed = False
        self._reads = 0

    @property
    def connected(self) -> bool:
        """False after ``close()`` or while the device is disconnected."""
        return not self._closed and self.device.connected

    @property
    def baud(self) -> int | None:
        """The host side's speed (None: matched to the device's, whatever it is)."""
        return self.host_baud

    @property
    def device_id(self) -> str:
        """The simulated device's id (registers 0x7F-0x84), known without asking it."""
        return self.device.device_id

    def _matched(self) -> bool:
        return self.host_baud is None or self.host_baud == self.device.settings.baud

    def read(self, timeout_s: float) -> list[Read]:
        """Bytes due since the last read, in chunks of at most ``MAX_READ_BYTES`` that end on
        whole ticks, each stamped when its last tick reached the host.

        When nothing is due, waits on the clock (up to ``timeout_s``) for the next tick, so a
        simulated clock advances as a blocking serial read would let real time pass.
        """
        if self._closed:
            raise TransportError(f"{self.url}: transport is closed")
        reads = self.device.poll_reads(MAX_READ_BYTES)
        if not reads and timeout_s > 0:
            rate = self.device.delivered_rate_hz() if self.device.connected else 0.0
            wait = min(timeout_s, 1.0 / rate + 0.002) if rate > 0 else timeout_s
            self.clock.sleep(wait)
            reads = self.device.poll_reads(MAX_READ_BYTES)
        if not reads or self._matched():
            return reads
        assert self.host_baud is not None
        self._reads += 1
        n = sum(len(d) for _, d in reads)
        data = garbage(n, self.host_baud, self.device.settings.baud, self._reads)
        t = self.clock.now_ns()
        return [(t, data[i:i + MAX_READ_BYTES]) for i in range(0, len(data), MAX_READ_BYTES)]

    def write(self, data: bytes) -> None:
        """Send a command; at a mismatched baud the device cannot understand it."""
        if self._closed:
            raise TransportError(f"{self.url}: transport is closed")
        if self._matched():
            self.device.write(data)

    def set_baud(self, baud: int) -> None:
        """Change the host-side speed."""
        self.host_baud = int(baud)

    def reopen(self) -> None:
        """Open again; fails while the device is disconnected."""
        if not self.device.connected:
            raise TransportError(f"{self.url}: the simulated sensor is disconnected")
        self._closed = False

    def close(self) -> None:
        """Idempotent."""
        self._closed = True
