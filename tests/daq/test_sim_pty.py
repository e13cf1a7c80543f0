"""`daq sim-device` on a real pseudo-terminal, driven through pyserial."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest
import serial
from typer.testing import CliRunner

from daq.cli import app
from daq.clock import SystemClock
from daq.sim import SimDevice, SimWorld
from daq.sim.pty import PtyDevice
from daq.wit import commands as cmd
from daq.wit.decoder import Decoder, RegisterReply

_LAUNCH = "from daq.cli import app; app()"


class SimProcess:
    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _LAUNCH, "sim-device", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        self.path = self.proc.stdout.readline().strip()
        assert self.path.startswith("/dev/"), self.proc.stderr.read() if self.proc.stderr else ""

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=10)


@pytest.fixture
def sim_device() -> Iterator[Callable[..., SimProcess]]:
    started: list[SimProcess] = []

    def start(*args: str) -> SimProcess:
        started.append(SimProcess(*args))
        return started[-1]

    yield start
    for p in started:
        p.stop()


@dataclass
class Received:
    n_samples: int = 0
    replies: list[RegisterReply] = field(default_factory=list)


@pytest.fixture
def pty_device() -> Iterator[Callable[..., PtyDevice]]:
    """A SimDevice on a real pty, served by a thread of this process (no start-up cost)."""
    servers: list[tuple[PtyDevice, threading.Thread]] = []
    stop = threading.Event()

    def start(**kw: Any) -> PtyDevice:
        faults = kw.pop("faults", [])
        world = SimWorld(SystemClock(), seed=len(servers))
        world.motor.set_frequency(3.0)
        world.motor.start()
        for kind, fkw in faults:
            world.inject(kind, "seat", **fkw)
        server = PtyDevice(SimDevice(world, "seat", **kw))
        thread = threading.Thread(target=server.serve, args=(stop.is_set,), daemon=True)
        thread.start()
        servers.append((server, thread))
        return server

    yield start
    stop.set()
    for server, thread in servers:
        thread.join(timeout=5)
        server.close()


def read_until(port: serial.Serial, dec: Decoder, done: Callable[[Received], bool],
               timeout_s: float = 5.0) -> Received:
    """Feed the decoder until ``done`` holds for all that came in, or fail at the timeout."""
    deadline = time.monotonic() + timeout_s
    got = Received()
    while time.monotonic() < deadline:
        d = dec.feed(port.read(4096))
        got.n_samples += d.n_samples
        got.replies += d.replies
        if done(got):
            return got
    pytest.fail(f"condition not met within {timeout_s} s; decoder {dec.stats}")


def test_register_read_through_pyserial(sim_device: Callable[..., SimProcess]) -> None:
    dev = sim_device("--placement", "forehead")
    with serial.Serial(dev.path, 921600, timeout=0.05) as port:
        dec = Decoder()
        read_until(port, dec, lambda d: d.n_samples > 0)
        port.write(cmd.read_register(cmd.REG_BAUD))
        dec.expect_read(cmd.REG_BAUD)
        got = read_until(port, dec, lambda d: bool(d.replies))
        assert got.replies[0].values[0] == cmd.BAUD_CODES[921600]
        assert dec.stats.checksum_errors == 0
        assert dec.stats.bytes_skipped == 0
        # Streams in real time at about 1600 Hz.
        t0 = time.monotonic()
        n = 0
        while time.monotonic() - t0 < 1.0:
            n += dec.feed(port.read(4096)).n_samples
        assert 1200 < n < 2000
    assert dev.stop() == 0  # SIGTERM: a clean exit


def test_baud_change_then_save_at_the_new_speed(pty_device: Callable[..., PtyDevice]) -> None:
    dev = pty_device()
    with serial.Serial(dev.path, 921600, timeout=0.05) as port:
        dec = Decoder()
        read_until(port, dec, lambda d: d.n_samples > 0)
        port.write(cmd.unlock())
        port.write(cmd.set_baud(115200))
        # The device switched at once: at the old speed only garbage arrives.
        garbage = Decoder()
        read_until(port, garbage, lambda d: garbage.stats.bytes_skipped > 200)
        later = Decoder()  # frames sent before the switch may still have been in the pty
        read_until(port, later, lambda d: later.stats.bytes_seen > 1000)
        assert later.stats.frames == 0
        port.baudrate = 115200
        port.reset_input_buffer()
        fresh = Decoder()
        read_until(port, fresh, lambda d: d.n_samples > 100)
        port.write(cmd.save())
        port.write(cmd.read_register(cmd.REG_BAUD))
        fresh.expect_read(cmd.REG_BAUD)
        got = read_until(port, fresh, lambda d: bool(d.replies))
        assert got.replies[0].values[0] == cmd.BAUD_CODES[115200]
        # 115 200 baud cannot carry 1600 acc frames/s: the part halves its rate.
        t0 = time.monotonic()
        n = 0
        while time.monotonic() - t0 < 1.0:
            n += fresh.feed(port.read(4096)).n_samples
        assert 600 < n < 1000


def test_wrong_host_baud_gives_garbage_only(pty_device: Callable[..., PtyDevice]) -> None:
    dev = pty_device(baud=230400)
    with serial.Serial(dev.path, 9600, timeout=0.05) as port:
        dec = Decoder()
        read_until(port, dec, lambda d: dec.stats.bytes_seen > 500)
        assert dec.stats.frames == 0


def test_disconnect_fault_closes_the_port(pty_device: Callable[..., PtyDevice]) -> None:
    dev = pty_device(faults=[("disconnect", {"at_s": 0.5})])
    with serial.Serial(dev.path, 921600, timeout=0.05) as port:
        deadline = time.monotonic() + 5
        with pytest.raises(serial.SerialException):  # noqa: PT012
            while time.monotonic() < deadline:
                port.read(4096)
    assert dev.closed


@pytest.mark.slow
def test_cli_disconnect_fault_ends_the_process(sim_device: Callable[..., SimProcess]) -> None:
    dev = sim_device("--fault", "disconnect@0.5")
    with serial.Serial(dev.path, 921600, timeout=0.05) as port:
        deadline = time.monotonic() + 5
        with pytest.raises(serial.SerialException):  # noqa: PT012
            while time.monotonic() < deadline:
                port.read(4096)
    assert dev.proc.wait(timeout=5) == 0


@pytest.mark.parametrize(("args", "message"), [
    (["--placement", "nose"], "unknown placement"),
    (["--baud", "12345"], "unsupported baud"),
    (["--fault", "explode@1"], "unknown fault"),
    (["--fault", "stall@soon"], "bad fault"),
    (["--framing", "morse"], "framing"),
])
def test_bad_arguments_exit_2_with_one_line(args: list[str], message: str) -> None:
    result = CliRunner().invoke(app, ["sim-device", *args])
    assert result.exit_code == 2
    assert message in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_sigterm_reports_exactly_what_the_host_can_receive(
        sim_device: Callable[..., SimProcess]) -> None:
    dev = sim_device("--placement", "seat")
    got = b""
    with serial.Serial(dev.path, 921600, timeout=0.05) as port:  # opening flushes its input
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.5:
            got += port.read(4096)
        dev.proc.send_signal(signal.SIGTERM)
        assert dev.proc.stdout is not None
        line = dev.proc.stdout.readline()
        while chunk := port.read(4096):  # the rest, until the port stays quiet for 50 ms
            got += chunk
    # the port was opened after streaming began, so this counts from the open, not the start
    assert f"sent {len(got) // 11} frames ({len(got)} bytes)" in line, line
    assert len(got) > 400 * 11
    dec = Decoder()
    assert dec.feed(got).n_samples == len(got) // 11
    assert dec.stats.bytes_skipped == 0
    # one SIGTERM and the host's close are enough: the device exits cleanly by itself (a second
    # SIGTERM here could land during interpreter shutdown, where the default action kills it)
    assert dev.proc.wait(timeout=10) == 0
