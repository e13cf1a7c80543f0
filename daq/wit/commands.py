"""WIT command encoder: every command is the five bytes ``FF AA <reg> <valL> <valH>``.

The caller owns the timing rules of ``docs/witmotion.md``: unlock, wait >= 50 ms, write, wait
50-100 ms, save; writes lock again 10 s after an unlock; read back to verify.
"""

from __future__ import annotations

from dataclasses import dataclass

HEADER = b"\xff\xaa"

# Register addresses.
REG_SAVE = 0x00
REG_CALSW = 0x01
REG_RSW = 0x02
REG_RRATE = 0x03
REG_BAUD = 0x04
REG_BANDWIDTH = 0x1F
REG_GYRORANGE = 0x20
REG_ACCRANGE = 0x21
REG_READ = 0x27
REG_VERSION = 0x2E
REG_CLOCK = 0x30
REG_BATTERY = 0x64
REG_UNLOCK = 0x69
REG_DEVICE_ID = 0x7F

UNLOCK_VALUE = 0xB588

#: Output rate (Hz) -> RRATE code. 125 Hz is code 0x0A (reads as 200 Hz on some parts).
RRATE_CODES: dict[float, int] = {
    0.2: 0x01, 0.5: 0x02, 1.0: 0x03, 2.0: 0x04, 5.0: 0x05, 10.0: 0x06,
    20.0: 0x07, 50.0: 0x08, 100.0: 0x09, 125.0: 0x0A, 200.0: 0x0B,
}
RRATE_SINGLE = 0x0C
RRATE_OFF = 0x0D

#: Baud rate -> BAUD code.
BAUD_CODES: dict[int, int] = {
    4800: 0x01, 9600: 0x02, 19200: 0x03, 38400: 0x04, 57600: 0x05,
    115200: 0x06, 230400: 0x07, 460800: 0x08, 921600: 0x09,
}

#: Filter bandwidth (Hz) -> BANDWIDTH code.
BANDWIDTH_CODES: dict[int, int] = {256: 0, 184: 1, 94: 2, 44: 3, 21: 4, 10: 5, 5: 6}

#: RSW content bits by name.
CONTENT_BITS: dict[str, int] = {
    "time": 0, "acc": 1, "gyro": 2, "angle": 3, "mag": 4, "port": 5,
    "pressure": 6, "gps": 7, "velocity": 8, "quaternion": 9, "gsa": 10,
}
RSW_DEFAULT = 0x001E


def write_register(reg: int, value: int) -> bytes:
    """The write command for one 16-bit register (value taken modulo 2**16)."""
    if not 0 <= reg <= 0xFF:
        raise ValueError(f"register address must be 0..0xFF, got {reg:#x}")
    v = int(value) & 0xFFFF
    return HEADER + bytes((reg, v & 0xFF, v >> 8))


def unlock() -> bytes:
    """Unlock writes for 10 s: ``FF AA 69 88 B5``."""
    return write_register(REG_UNLOCK, UNLOCK_VALUE)


def save() -> bytes:
    """Save the configuration to flash: ``FF AA 00 00 00``."""
    return write_register(REG_SAVE, 0x0000)


def reboot() -> bytes:
    """Reboot the device: ``FF AA 00 FF 00``."""
    return write_register(REG_SAVE, 0x00FF)


def set_rate(hz: float) -> bytes:
    """Set the output rate RRATE; ``hz`` must be one of ``RRATE_CODES``."""
    code = RRATE_CODES.get(float(hz))
    if code is None:
        raise ValueError(f"unsupported output rate {hz} Hz; choose one of {_keys(RRATE_CODES)}")
    return write_register(REG_RRATE, code)


def set_baud(baud: int) -> bytes:
    """Set the serial baud rate; the device switches at once, send SAVE at the new speed."""
    code = BAUD_CODES.get(int(baud))
    if code is None:
        raise ValueError(f"unsupported baud rate {baud}; choose one of {_keys(BAUD_CODES)}")
    return write_register(REG_BAUD, code)


def set_bandwidth(hz: int) -> bytes:
    """Set the digital filter bandwidth in Hz; ``hz`` must be one of ``BANDWIDTH_CODES``."""
    code = BANDWIDTH_CODES.get(int(hz))
    if code is None:
        raise ValueError(f"unsupported bandwidth {hz} Hz; choose one of {_keys(BANDWIDTH_CODES)}")
    return write_register(REG_BANDWIDTH, code)


def content_rsw(*names: str) -> int:
    """The RSW bit mask enabling the named frame contents (see ``CONTENT_BITS``)."""
    rsw = 0
    for name in names:
        if name not in CONTENT_BITS:
            raise ValueError(f"unknown content {name!r}; choose from {', '.join(CONTENT_BITS)}")
        rsw |= 1 << CONTENT_BITS[name]
    return rsw


def set_content(rsw: int) -> bytes:
    """Select the streamed frame types with an RSW bit mask (0..0x07FF)."""
    if not 0 <= rsw <= 0x07FF:
        raise ValueError(f"RSW content mask must be 0..0x7FF, got {rsw:#x}")
    return write_register(REG_RSW, rsw)


def calibrate_acc(start: bool) -> bytes:
    """Start (hold still ~5 s) or end accelerometer calibration; SAVE after ending it."""
    return write_register(REG_CALSW, 1 if start else 0)


def read_register(reg: int) -> bytes:
    """Ask for registers ``reg``..``reg+3`` (serial reply 0x5F) or ``reg``..``reg+7`` (BLE 0x71)."""
    return write_register(REG_READ, reg)


@dataclass(frozen=True)
class RegisterWrite:
    """One parsed host command: register and 16-bit value."""

    reg: int
    value: int


def parse_commands(data: bytes) -> tuple[list[RegisterWrite], bytes]:
    """Split host-to-device bytes into commands; returns them and the unparsed tail.

    Bytes before an ``FF AA`` header are dropped one at a time (resync), and an incomplete
    command at the end is returned so the caller can prepend it to the next read.
    """
    cmds: list[RegisterWrite] = []
    i = 0
    n = len(data)
    while i < n:
        j = data.find(HEADER, i)
        if j < 0:
            # Keep a trailing FF, it may start the next header.
            return cmds, data[-1:] if data.endswith(b"\xff") else b""
        if j + 5 > n:
            return cmds, data[j:]
        cmds.append(RegisterWrite(data[j + 2], data[j + 3] | data[j + 4] << 8))
        i = j + 5
    return cmds, b""


def _keys(table: dict[float, int] | dict[int, int]) -> str:
    return ", ".join(f"{k:g}" for k in table)
