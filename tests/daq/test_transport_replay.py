"""replay:// of raw captures, and URL errors of the factory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from daq.clock import SimulatedClock
from daq.transports import TransportError, open_transport
from daq.wit.decoder import Decoder
from daq.wit.frames import encode_standard


def test_raw_capture_replays_every_byte(tmp_path: Path) -> None:
    raw = np.arange(4 * 300, dtype=np.int16).reshape(300, 4)
    data = encode_standard(0x51, raw)
    f = tmp_path / "cap.bin"
    f.write_bytes(data)
    t = open_transport(f"replay://{f}", SimulatedClock())
    got = b""
    while t.connected:
        got += b"".join(d for _, d in t.read(0.0))
    assert got == data
    assert Decoder().feed(got).n_samples == 300


def test_paced_raw_capture_follows_the_line_rate(tmp_path: Path) -> None:
    f = tmp_path / "cap.bin"
    f.write_bytes(bytes(9600))  # one second at 96000 bits/s
    clock = SimulatedClock()
    t = open_transport(f"replay://{f}?baud=96000", clock)
    first = t.read(0.1)
    assert sum(len(d) for _, d in first) < 9600
    while t.connected:
        t.read(0.1)
    assert clock.now_ns() == pytest.approx(1e9, rel=0.1)


@pytest.mark.parametrize(
    ("url", "match"),
    [
        ("/dev/ttyUSB0", "not a transport URL"),
        ("tcp://host:1", "unknown scheme 'tcp'"),
        ("replay:///no/such/file", "no such file"),
        ("sim://seat", "needs the simulated rig"),
    ],
)
def test_bad_urls(url: str, match: str) -> None:
    with pytest.raises(TransportError, match=match):
        open_transport(url, SimulatedClock())
