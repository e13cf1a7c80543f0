"""The serial path through a real pty: `daq sim-device` <-> pyserial <-> codec."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from daq.clock import SystemClock
from daq.sensor import Sensor
from daq.stream import SampleBatch
from daq.transports import TransportError, open_transport
from daq.wit import commands as cmd

ROOT = Path(__file__).resolve().parents[2]


def start_device(*args: str) -> tuple[subprocess.Popen[str], str]:
    """Run `daq sim-device` and return it with the pty path of its first stdout line."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "daq", "sim-device", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
    )
    assert proc.stdout is not None
    path = proc.stdout.readline().strip()
    assert path.startswith("/dev/"), proc.stderr.read() if proc.stderr else path
    return proc, path


@pytest.fixture
def device() -> Iterator[Callable[..., str]]:
    procs: list[subprocess.Popen[str]] = []

    def start(*args: str) -> str:
        proc, path = start_device(*args)
        procs.append(proc)
        return path

    yield start
    for p in procs:
        p.terminate()
        p.wait(timeout=10)


def poll_until(sensor: Sensor, cond: Callable[[], bool], timeout_s: float = 5.0) -> list[object]:
    items: list[object] = []
    end = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < end, "condition not reached in time"
        items += sensor.poll(0.05)
    return items


def test_streaming_register_read_and_health(device: Callable[..., str]) -> None:
    path = device("--placement", "seat", "--seed", "3")
    clock = SystemClock()
    sensor = Sensor("seat", open_transport(f"serial://{path}?baud=921600", clock), 1600.0)
    try:
        batches: list[SampleBatch] = []
        start = clock.now_ns()
        while clock.now_ns() - start < 1.5e9:
            batches += [b for b in sensor.poll(0.05) if isinstance(b, SampleBatch)]
        n = sum(len(b) for b in batches)
        assert n > 0.8 * 1600 * 1.5
        # batches tile the index range and time only moves forward
        assert [b.first_index for b in batches[1:]] == [
            b.first_index + len(b) for b in batches[:-1]
        ]
        assert all(len(b) <= 160 for b in batches)
        assert sensor.decoder.stats.checksum_errors == 0
        # the seat patch is nearly level: |a| close to 1 g
        az = batches[-1].columns["az"]
        assert abs(float(abs(az).mean()) - 1.0) < 0.2
        assert sensor.device.read_registers(cmd.REG_BAUD)[0] == cmd.BAUD_CODES[921600]
        assert len(sensor.device.read_device_id()) == 24
        h = sensor.health()
        assert h.connected
        assert h.message == ""
    finally:
        sensor.close()


def test_config_readback_and_baud_change(device: Callable[..., str]) -> None:
    path = device("--placement", "plate", "--baud", "115200", "--rate", "200")
    clock = SystemClock()
    sensor = Sensor("plate", open_transport(f"serial://{path}?baud=115200", clock), 200.0)
    try:
        checks = sensor.device.configure(rate_hz=100, baud=230400)
        assert {c.name: c.ok for c in checks} == {"rate": True, "baud": True}
        # the device now talks at the new speed: frames still decode, replies still come
        errors = sensor.decoder.stats.checksum_errors
        frames = sensor.decoder.stats.frames
        poll_until(sensor, lambda: sensor.decoder.stats.frames > frames + 50)
        assert sensor.device.read_registers(cmd.REG_RRATE)[0] == cmd.RRATE_CODES[100.0]
        assert sensor.decoder.stats.checksum_errors - errors < 5
    finally:
        sensor.close()
    # and a host still at the old speed sees garbage, not frames
    old = Sensor("plate", open_transport(f"serial://{path}?baud=115200", clock), 100.0)
    try:
        poll_until(old, lambda: old.decoder.stats.bytes_seen > 500)
        assert old.decoder.stats.frames < 5
    finally:
        old.close()


@pytest.mark.slow
def test_disconnect_then_reconnect(device: Callable[..., str], tmp_path: Path) -> None:
    # a stable name (like /dev/serial/by-id) that points at whichever pty is current
    link = tmp_path / "ttyWIT"
    link.symlink_to(device("--fault", "disconnect@0.5"))
    clock = SystemClock()
    sensor = Sensor("seat", open_transport(f"serial://{link}?baud=921600", clock), 1600.0,
                    auto_reconnect=False)
    try:
        poll_until(sensor, lambda: not sensor.transport.connected)
        h = sensor.health()
        assert not h.connected
        assert "disconnected" in h.message
        with pytest.raises(TransportError):
            sensor.reconnect()  # nothing there any more
        link.unlink()
        link.symlink_to(device())
        sensor.reconnect()
        before = sensor.decoder.stats.frames
        poll_until(sensor, lambda: sensor.decoder.stats.frames > before + 100)
        assert sensor.health().connected
    finally:
        sensor.close()


def test_bad_serial_urls() -> None:
    clock = SystemClock()
    with pytest.raises(TransportError, match="baud must be a number"):
        open_transport("serial:///dev/ttyUSB0?baud=fast", clock)
    with pytest.raises(TransportError, match="cannot open"):
        open_transport("serial:///dev/does-not-exist?baud=9600", clock)
    with pytest.raises(TransportError, match="unknown option"):
        open_transport("serial:///dev/ttyUSB0?speed=1", clock)
    assert not os.path.exists("/dev/does-not-exist")
