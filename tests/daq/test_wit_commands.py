"""Command encoder: byte-exact against the register table of docs/witmotion.md."""

from __future__ import annotations

import pytest

from daq.wit import commands as c


@pytest.mark.parametrize(
    ("cmd", "expected"),
    [
        (c.unlock(), "FF AA 69 88 B5"),
        (c.save(), "FF AA 00 00 00"),
        (c.reboot(), "FF AA 00 FF 00"),
        (c.set_rate(10), "FF AA 03 06 00"),
        (c.set_rate(0.2), "FF AA 03 01 00"),
        (c.set_rate(200), "FF AA 03 0B 00"),
        (c.set_baud(9600), "FF AA 04 02 00"),
        (c.set_baud(230400), "FF AA 04 07 00"),
        (c.set_baud(921600), "FF AA 04 09 00"),
        (c.set_bandwidth(256), "FF AA 1F 00 00"),
        (c.set_bandwidth(5), "FF AA 1F 06 00"),
        (c.set_content(0x001E), "FF AA 02 1E 00"),
        (c.set_content(c.content_rsw("acc", "quaternion")), "FF AA 02 02 02"),
        (c.calibrate_acc(True), "FF AA 01 01 00"),
        (c.calibrate_acc(False), "FF AA 01 00 00"),
        (c.read_register(0x03), "FF AA 27 03 00"),
        (c.read_register(0x7F), "FF AA 27 7F 00"),
    ],
)
def test_command_bytes(cmd: bytes, expected: str) -> None:
    assert cmd == bytes.fromhex(expected)


def test_default_content_is_acc_gyro_angle_mag() -> None:
    assert c.content_rsw("acc", "gyro", "angle", "mag") == c.RSW_DEFAULT


@pytest.mark.parametrize(
    ("fn", "arg"),
    [(c.set_rate, 1600), (c.set_baud, 1000000), (c.set_bandwidth, 100), (c.set_content, 0x800)],
)
def test_unsupported_values_raise_clear_errors(fn: object, arg: int) -> None:
    with pytest.raises(ValueError, match=r"unsupported|must be"):
        fn(arg)  # type: ignore[operator]


def test_parse_commands_resyncs_and_keeps_tail() -> None:
    stream = b"\x00" + c.unlock() + b"\x13" + c.set_rate(100) + c.save()[:3]
    cmds, tail = c.parse_commands(stream)
    assert cmds == [c.RegisterWrite(0x69, 0xB588), c.RegisterWrite(0x03, 0x09)]
    more, rest = c.parse_commands(tail + c.save()[3:])
    assert more == [c.RegisterWrite(0x00, 0)]
    assert rest == b""
