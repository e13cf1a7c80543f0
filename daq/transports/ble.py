"""``ble://AA:BB:CC:DD:EE:FF`` transport through bleak (WT9011DCL-style BLE 5.0 parts).

Notifications of characteristic ``...ffe4`` carry 20-byte ``55 61`` packets (one, several or
a split one per notification); commands are written to ``...ffe9``. bleak is asynchronous,
so an event loop runs in a thread of its own; every notification is stamped with the session
clock as it arrives and queued. When the link drops, the transport reconnects with
exponential backoff. Untested against a real device: the tests use a fake client.
"""

from __future__ import annotations

import asyncio
import contextlib
import queue
import threading
from collections.abc import Callable
from typing import Any, Protocol
from urllib.parse import urlsplit

from daq.clock import Clock
from daq.transports.base import Read, Transport, TransportError, drain

NOTIFY_UUID = "0000ffe4-0000-1000-8000-00805f9a34fb"
WRITE_UUID = "0000ffe9-0000-1000-8000-00805f9a34fb"


def characteristic_uuid(client: Any, short: str, default: str) -> str:
    """The UUID of the discovered characteristic whose 16-bit part is ``short`` (``ffe4``),
    else ``default``: one third-party report has the base ``...9b34fb`` on some units instead
    of the vendor SDK's ``...9a34fb`` (docs/witmotion.md), and the 16-bit part is what both
    agree on."""
    for service in getattr(client, "services", None) or ():
        for char in getattr(service, "characteristics", ()):
            uuid = str(getattr(char, "uuid", ""))
            if uuid.lower().startswith(f"0000{short}-"):
                return uuid
    return default
#: seconds between reconnection attempts; the last value repeats
BACKOFF_S: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0, 8.0, 15.0)


class BleClient(Protocol):
    """The part of ``bleak.BleakClient`` this transport uses."""

    @property
    def is_connected(self) -> bool: ...

    async def connect(self) -> Any: ...

    async def disconnect(self) -> Any: ...

    async def start_notify(
        self, char_specifier: str, callback: Callable[[Any, bytearray], None]
    ) -> None: ...

    async def write_gatt_char(
        self, char_specifier: str, data: bytes, response: bool | None = None
    ) -> None: ...


#: builds a client from (address, disconnected_callback), like ``bleak.BleakClient``
ClientFactory = Callable[[str, Callable[[Any], None]], BleClient]


def _bleak_factory(address: str, on_disconnect: Callable[[Any], None]) -> BleClient:
    try:
        from bleak import BleakClient
    except ImportError:  # pragma: no cover - bleak is an optional extra
        raise TransportError("ble:// needs bleak: pip install 'wbv-lab[ble]'") from None
    client: BleClient = BleakClient(address, disconnected_callback=on_disconnect)
    return client


def parse_ble_url(url: str) -> str:
    """``ble://AA:BB:CC:DD:EE:FF`` -> ``AA:BB:CC:DD:EE:FF`` (macOS UUID addresses pass too)."""
    address = urlsplit(url).netloc or url.removeprefix("ble://")
    if not address:
        raise TransportError(f"{url}: no device address (expected ble://AA:BB:CC:DD:EE:FF)")
    return address


class BleTransport(Transport):
    """A BLE notification stream; see the module docstring."""

    def __init__(
        self,
        url: str,
        clock: Clock,
        *,
        client_factory: ClientFactory | None = None,
        backoff_s: tuple[float, ...] = BACKOFF_S,
        connect_timeout_s: float = 30.0,
    ) -> None:
        super().__init__(url, clock)
        self.address = parse_ble_url(url)
        self._factory = client_factory or _bleak_factory
        self._backoff_s = backoff_s
        self._queue: queue.Queue[Read] = queue.Queue()
        self._write_uuid = WRITE_UUID
        self._connected = False
        self._closing = False
        self._reconnecting = False
        #: connection attempts made, and reconnections after a drop (for health and tests)
        self.attempts = 0
        self.reconnects = 0
        self.error = ""
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(
            target=self._loop.run_forever, name=f"ble {self.address}", daemon=True
        )
        self._thread.start()
        self._client = self._factory(self.address, self._on_disconnect)
        fut = asyncio.run_coroutine_threadsafe(self._connect_once(), self._loop)
        try:
            fut.result(timeout=connect_timeout_s)
        except Exception as exc:
            self.close()
            raise TransportError(
                f"cannot connect to {self.address}: {exc or type(exc).__name__} "
                "(is it awake and in range? BLE sensors sleep when still: move it)"
            ) from None

    async def _connect_once(self) -> None:
        self.attempts += 1
        await self._client.connect()
        self._write_uuid = characteristic_uuid(self._client, "ffe9", WRITE_UUID)
        await self._client.start_notify(characteristic_uuid(self._client, "ffe4", NOTIFY_UUID),
                                        self._on_notify)
        self._connected = True
        self.error = ""

    def _on_notify(self, _sender: Any, data: bytearray) -> None:
        self._queue.put((self.clock.now_ns(), bytes(data)))

    def _on_disconnect(self, _client: Any) -> None:
        self._connected = False
        if not self._closing:
            self._loop.call_soon_threadsafe(self._spawn_reconnect)

    def _spawn_reconnect(self) -> None:
        if not self._reconnecting:
            self._reconnecting = True
            self._loop.create_task(self._reconnect())

    async def _reconnect(self) -> None:
        try:
            await self._reconnect_loop()
        finally:
            self._reconnecting = False

    async def _reconnect_loop(self) -> None:
        i = 0
        while not self._closing and not self._connected:
            delay = self._backoff_s[min(i, len(self._backoff_s) - 1)]
            # the clock decides how long a second is, so tests run on a simulated clock
            await asyncio.to_thread(self.clock.sleep, delay)
            if self._closing:
                return
            try:
                await self._connect_once()
                self.reconnects += 1
            except Exception as exc:
                self.error = str(exc) or type(exc).__name__
                i += 1

    @property
    def connected(self) -> bool:
        return self._connected

    def read(self, timeout_s: float) -> list[Read]:
        """Queued notifications, oldest first; waits up to ``timeout_s`` for one."""
        return drain(self._queue, timeout_s)

    def write(self, data: bytes) -> None:
        if not self._connected:
            raise TransportError(f"{self.address}: not connected")
        fut = asyncio.run_coroutine_threadsafe(
            self._client.write_gatt_char(self._write_uuid, bytes(data),
                                         response=False), self._loop
        )
        try:
            fut.result(timeout=5.0)
        except Exception as exc:
            raise TransportError(f"{self.address}: write failed: {exc}") from None

    def reopen(self) -> None:
        """Start a reconnection now if the link is down (it also restarts by itself)."""
        if not self._connected and not self._closing:
            self._loop.call_soon_threadsafe(self._spawn_reconnect)

    def close(self) -> None:
        if self._closing:
            return
        self._closing = True
        if self._connected:
            fut = asyncio.run_coroutine_threadsafe(self._client.disconnect(), self._loop)
            # closing anyway: a failed disconnect leaves nothing to clean up
            with contextlib.suppress(Exception):
                fut.result(timeout=5.0)
        self._connected = False
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=2.0)
