"""BLE transport against a fake bleak client: split/merged notifications, backoff."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from daq.clock import SimulatedClock
from daq.transports import TransportError, open_transport
from daq.transports.ble import NOTIFY_UUID, WRITE_UUID, BleTransport
from daq.wit.decoder import Decoder
from daq.wit.frames import encode_packet61


class FakeClient:
    """Stands in for bleak.BleakClient: connect fails `failures` times, records attempts."""

    def __init__(self, clock: SimulatedClock, failures: int = 0) -> None:
        self.clock = clock
        self.failures = failures
        self.attempt_ns: list[int] = []
        self.written: list[tuple[str, bytes]] = []
        self.callback: Callable[[Any, bytearray], None] | None = None
        self.on_disconnect: Callable[[Any], None] | None = None
        self.is_connected = False

    def factory(self, address: str, on_disconnect: Callable[[Any], None]) -> FakeClient:
        self.address = address
        self.on_disconnect = on_disconnect
        return self

    async def connect(self) -> None:
        self.attempt_ns.append(self.clock.now_ns())
        if self.failures > 0:
            self.failures -= 1
            raise OSError("device not found")
        self.is_connected = True

    async def disconnect(self) -> None:
        self.is_connected = False

    async def start_notify(self, uuid: str, cb: Callable[[Any, bytearray], None]) -> None:
        assert uuid == NOTIFY_UUID
        self.callback = cb

    async def write_gatt_char(self, uuid: str, data: bytes, response: bool | None = None) -> None:
        self.written.append((uuid, bytes(data)))

    def notify(self, data: bytes) -> None:
        assert self.callback is not None
        self.callback(None, bytearray(data))

    def drop_link(self) -> None:
        self.is_connected = False
        assert self.on_disconnect is not None
        self.on_disconnect(self)


def wait_for(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < end, "condition not reached in time"
        time.sleep(0.001)  # polling a background thread, not pacing the test


def test_split_and_merged_notifications_decode_every_packet() -> None:
    clock = SimulatedClock()
    fake = FakeClient(clock)
    t = open_transport("ble://AA:BB:CC:DD:EE:FF", clock, client_factory=fake.factory)
    assert isinstance(t, BleTransport)
    assert t.connected
    assert fake.address == "AA:BB:CC:DD:EE:FF"
    raw = np.arange(9 * 10, dtype=np.int16).reshape(10, 9) * 37
    stream = encode_packet61(raw)
    # one split packet, then three packets in one notification, then the rest
    for piece in (stream[:7], stream[7:20], stream[20:80], stream[80:]):
        clock.advance_ns(1_000_000)
        fake.notify(piece)
    reads = t.read(1.0)
    assert [len(d) for _, d in reads] == [7, 13, 60, 120]
    assert [ts for ts, _ in reads] == [1_000_000, 2_000_000, 3_000_000, 4_000_000]
    dec = Decoder()
    n = sum(dec.feed(d).n_samples for _, d in reads)
    assert n == 10
    t.write(b"\xff\xaa\x27\x03\x00")
    assert fake.written == [(WRITE_UUID, b"\xff\xaa\x27\x03\x00")]
    t.close()


def test_reconnect_with_backoff_on_the_injected_clock() -> None:
    clock = SimulatedClock()
    fake = FakeClient(clock)
    t = BleTransport("ble://AA:BB", clock, client_factory=fake.factory, backoff_s=(0.5, 1, 2))
    fake.failures = 3
    fake.drop_link()
    wait_for(lambda: t.connected)
    gaps = np.diff(fake.attempt_ns) / 1e9
    # first connect, then failing attempts 0.5, 1, 2 s apart and a success 2 s after that
    assert gaps.tolist() == [0.5, 1.0, 2.0, 2.0]
    assert t.reconnects == 1
    t.close()


def test_connect_failure_is_a_clear_error() -> None:
    clock = SimulatedClock()
    fake = FakeClient(clock, failures=1)
    with pytest.raises(TransportError, match="awake and in range"):
        BleTransport("ble://AA:BB", clock, client_factory=fake.factory)
    with pytest.raises(TransportError, match="no device address"):
        BleTransport("ble://", clock, client_factory=fake.factory)


def test_characteristics_are_matched_on_their_16_bit_part() -> None:
    from types import SimpleNamespace

    from daq.transports.ble import NOTIFY_UUID, characteristic_uuid

    other_base = "0000ffe4-0000-1000-8000-00805f9b34fb"
    client = SimpleNamespace(services=[SimpleNamespace(characteristics=[
        SimpleNamespace(uuid="0000ffe9-0000-1000-8000-00805f9b34fb"),
        SimpleNamespace(uuid=other_base)])])
    assert characteristic_uuid(client, "ffe4", NOTIFY_UUID) == other_base
    assert characteristic_uuid(SimpleNamespace(), "ffe4", NOTIFY_UUID) == NOTIFY_UUID
