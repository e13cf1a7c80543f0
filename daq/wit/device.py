"""The WIT register driver: read registers, the device id, configure, and probe a device.

The driver is apart from the link it talks through (as pymeasure keeps an instrument apart
from its adapter): a ``RegisterPort`` is either a sensor's stream (``daq.sensor.Sensor``,
which keeps the samples that arrive while the driver waits for a reply) or a bare transport
(``TransportPort``, for ``daq probe``). Timing rules follow ``docs/witmotion.md``: unlock,
wait >= 50 ms, write, wait 50-100 ms, save; read every setting back.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from daq.clock import Clock
from daq.sample_times import SampleTimeModel
from daq.transports.base import Transport, TransportError
from daq.wit import commands as cmd
from daq.wit.decoder import Decoder, RegisterReply, framing_of

DEVICE_ID_REGISTERS = 6  #: 0x7F..0x84
#: bauds tried by ``probe``, most likely first (the study's speeds, then the factory one)
PROBE_BAUDS = (921600, 460800, 230400, 115200, 9600, 57600, 38400, 19200, 4800)


class RegisterPort(Protocol):
    """The link the driver talks through; see the module docstring."""

    clock: Clock
    #: register replies received and not yet taken (the driver clears it before a read)
    replies: list[RegisterReply]

    @property
    def url(self) -> str: ...

    @property
    def connected(self) -> bool: ...

    def write(self, data: bytes) -> None:
        """Send a command."""
        ...

    def expect_read(self, reg: int) -> None:
        """Name the register a read asks for (a serial 0x5F reply does not say)."""
        ...

    def pump(self, timeout_s: float) -> None:
        """Take what arrived, waiting up to ``timeout_s``; replies go to ``replies``."""
        ...

    def set_baud(self, baud: int) -> None:
        """Switch the host side's speed."""
        ...


class TransportLink:
    """What a ``RegisterPort`` passes straight to its ``transport`` (with its decoder)."""

    transport: Transport
    decoder: Decoder

    @property
    def url(self) -> str:
        """The transport's URL."""
        return self.transport.url

    @property
    def connected(self) -> bool:
        """Whether the transport is connected."""
        return self.transport.connected

    def write(self, data: bytes) -> None:
        """Send a command to the device."""
        self.transport.write(data)

    def expect_read(self, reg: int) -> None:
        """Name the register a pending read asked for."""
        self.decoder.expect_read(reg)

    def set_baud(self, baud: int) -> None:
        """Switch the host side's speed."""
        self.transport.set_baud(baud)


class TransportPort(TransportLink):
    """A ``RegisterPort`` over a bare transport: a decoder of its own, samples dropped."""

    def __init__(self, transport: Transport, clock: Clock) -> None:
        self.transport = transport
        self.clock = clock
        self.decoder = Decoder()
        self.replies: list[RegisterReply] = []

    def pump(self, timeout_s: float) -> None:
        """Take what arrived; its register replies go to ``replies``."""
        data = b"".join(d for _, d in self.transport.read(timeout_s))
        if data:
            self.replies.extend(self.decoder.feed(data).replies)


@dataclass(frozen=True)
class ConfigCheck:
    """One register written by ``WitDevice.configure`` and what the device reads back."""

    name: str
    register: int
    wanted: int
    read_back: int | None

    @property
    def ok(self) -> bool:
        """True when the read-back value equals the written one."""
        return self.read_back == self.wanted


def format_device_id(values: tuple[int, ...] | list[int]) -> str:
    """Device id registers 0x7F-0x84 as 24 upper-case hex digits."""
    return "".join(f"{v & 0xFFFF:04X}" for v in values)


class WitDevice:
    """The registers of one WT9011G4K, through ``port``."""

    def __init__(self, port: RegisterPort) -> None:
        self.port = port

    def read_registers(self, reg: int, timeout_s: float = 1.0, tries: int = 3) -> tuple[int, ...]:
        """Values of registers ``reg``.. (4 on serial, 8 on BLE); raises ``TransportError``.

        What else arrives meanwhile stays with the port (a sensor keeps it for its next
        ``poll()``), so nothing is lost while waiting.
        """
        port, clock = self.port, self.port.clock
        for _ in range(tries):
            port.replies.clear()
            port.expect_read(reg)
            port.write(cmd.read_register(reg))
            deadline = clock.now_ns() + int(timeout_s * 1e9)
            while clock.now_ns() < deadline:
                port.pump(0.02)
                for reply in port.replies:
                    if reply.first_register in (reg, None):
                        port.replies.clear()
                        return reply.values
                if not port.connected:
                    raise TransportError(f"{port.url}: disconnected")
                clock.sleep(0.005)
        raise TransportError(
            f"{port.url}: no answer to a read of register 0x{reg:02X} "
            f"({tries} tries): wrong baud rate, or not a WIT device?"
        )

    def read_device_id(self) -> str:
        """The device id (registers 0x7F-0x84) as 24 hex digits."""
        values = list(self.read_registers(cmd.REG_DEVICE_ID))
        if len(values) < DEVICE_ID_REGISTERS:
            values += list(self.read_registers(cmd.REG_DEVICE_ID + len(values)))
        return format_device_id(values[:DEVICE_ID_REGISTERS])

    def _command(self, data: bytes, wait_s: float = 0.1) -> None:
        self.port.write(data)
        self.port.clock.sleep(wait_s)
        self.port.pump(0.0)

    def configure(
        self,
        *,
        rate_hz: float | None = None,
        baud: int | None = None,
        bandwidth_hz: int | None = None,
        rsw: int | None = None,
        calibrate_s: float | None = None,
    ) -> list[ConfigCheck]:
        """Write settings, save them, and read every one back (``docs/witmotion.md`` timing).

        Bad values raise ``ValueError`` before anything is sent. A baud change switches the
        host side right after the BAUD write and sends SAVE at the new speed. Returns one
        ``ConfigCheck`` per written register; the caller decides what a mismatch means.
        """
        writes: list[tuple[str, int, bytes, int]] = []
        if rate_hz is not None:
            data = cmd.set_rate(rate_hz)
            writes.append(("rate", cmd.REG_RRATE, data, data[3] | data[4] << 8))
        if bandwidth_hz is not None:
            data = cmd.set_bandwidth(bandwidth_hz)
            writes.append(("bandwidth", cmd.REG_BANDWIDTH, data, data[3] | data[4] << 8))
        if rsw is not None:
            writes.append(("content", cmd.REG_RSW, cmd.set_content(rsw), rsw))
        baud_cmd = cmd.set_baud(baud) if baud is not None else None
        self._command(cmd.unlock(), 0.06)
        for _, _, data, _ in writes:
            self._command(data, 0.08)
        if calibrate_s is not None:
            self._command(cmd.calibrate_acc(True), calibrate_s)
            self._command(cmd.calibrate_acc(False), 0.08)
        if baud_cmd is not None and baud is not None:
            # let the command leave the host buffer before the host changes speed
            self._command(baud_cmd, 0.05)
            self.port.set_baud(baud)
            self.port.clock.sleep(0.1)
            writes.append(("baud", cmd.REG_BAUD, baud_cmd, baud_cmd[3] | baud_cmd[4] << 8))
        self._command(cmd.save(), 0.2)
        checks: list[ConfigCheck] = []
        for name, reg, _, wanted in writes:
            try:
                got: int | None = self.read_registers(reg)[0]
            except TransportError:
                got = None
            checks.append(ConfigCheck(name, reg, wanted, got))
        return checks


# --- probe ---------------------------------------------------------------------------------


@dataclass
class ProbeResult:
    """What ``probe`` found out about one device."""

    url: str
    baud: int | None = None
    framing: str | None = None
    registers: dict[str, str] = field(default_factory=dict)
    configured_hz: float | None = None
    delivered_hz: float = 0.0
    problems: list[str] = field(default_factory=list)


def _collect(transport: Transport, clock: Clock, seconds: float) -> bytes:
    end = clock.now_ns() + int(seconds * 1e9)
    out = bytearray()
    while clock.now_ns() < end and transport.connected:
        for _, data in transport.read(0.05):
            out += data
    return bytes(out)


def _looks_valid(data: bytes) -> bool:
    dec = Decoder()
    dec.feed(data)
    good = dec.stats.bytes_seen - dec.stats.bytes_skipped
    return dec.stats.frames >= 5 and good >= 0.5 * max(1, dec.stats.bytes_seen)


def _delivered_hz(transport: Transport, clock: Clock, nominal_hz: float, seconds: float) -> float:
    """The rate the device delivers, Hz: its samples on a sample-time model for ``seconds``."""
    decoder = Decoder()
    model = SampleTimeModel(nominal_hz)
    start = clock.now_ns()
    while clock.now_ns() - start < seconds * 1e9 and transport.connected:
        try:
            reads = transport.read(0.05)
        except TransportError:
            break
        if reads:
            _, n_per_read = decoder.feed_reads([d for _, d in reads])
            model.update(np.array([t for t, _ in reads], dtype=np.int64), n_per_read)
    return model.delivered_hz(clock.now_ns())


def probe(transport: Transport, clock: Clock, seconds: float = 3.0) -> ProbeResult:
    """Find baud and framing, read the main registers, measure the delivered rate (Hz)."""
    res = ProbeResult(transport.url)
    data = _collect(transport, clock, 0.3)
    if not _looks_valid(data):
        for baud in PROBE_BAUDS:
            try:
                transport.set_baud(baud)
            except TransportError:
                break  # BLE, replay: no baud to search
            transport.read(0.0)  # bytes of the previous speed
            _collect(transport, clock, 0.05)
            data = _collect(transport, clock, 0.3)
            if _looks_valid(data):
                res.baud = baud
                break
    else:
        res.baud = transport.baud
    if not data:
        res.problems.append(
            "silent: no bytes at all. Switched on? Asleep (BLE parts sleep when still)? "
            "Output rate set to off? Right port?"
        )
        return res
    if not _looks_valid(data):
        res.problems.append(
            "bytes arrive but no valid WIT frames at any baud rate: not a WIT device, "
            "or a framing this software does not know"
        )
        return res
    res.framing = framing_of(data)
    device = WitDevice(TransportPort(transport, clock))
    for name, reg in (
        ("rate code (RRATE)", cmd.REG_RRATE),
        ("content (RSW)", cmd.REG_RSW),
        ("bandwidth code", cmd.REG_BANDWIDTH),
        ("baud code", cmd.REG_BAUD),
    ):
        try:
            v = device.read_registers(reg, timeout_s=0.5, tries=2)[0]
        except TransportError:
            res.registers[name] = "no answer"
            continue
        res.registers[name] = f"0x{v:04X}"
        if reg == cmd.REG_BAUD and res.baud is None:
            res.baud = {c: b for b, c in cmd.BAUD_CODES.items()}.get(v)
        if reg == cmd.REG_RRATE:
            rates = {c: hz for hz, c in cmd.RRATE_CODES.items()}
            res.configured_hz = rates.get(v)
    try:
        version = device.read_registers(cmd.REG_VERSION, timeout_s=0.5, tries=2)[:2]
        res.registers["version"] = ".".join(f"{v:04X}" for v in version)
        res.registers["device id"] = device.read_device_id()
    except TransportError:
        res.registers.setdefault("version", "no answer")
    if all(v == "no answer" for v in res.registers.values()):
        res.problems.append(
            "streams but answers no register read: writes may not reach it (TX wire?)"
        )
    res.delivered_hz = _delivered_hz(transport, clock, res.configured_hz or 1.0, seconds)
    if res.configured_hz and res.delivered_hz < 0.95 * res.configured_hz:
        res.problems.append(
            f"delivers {res.delivered_hz:.0f} Hz of the {res.configured_hz:g} Hz configured: "
            "baud rate too low for the content (use `daq config --baud 921600`)"
        )
    return res
