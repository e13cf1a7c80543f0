"""Generator of sample_data/capture_seat.wit: a seat sensor capture with faults.

Run ``.venv/bin/python -m tests.daq.wit_capture`` from the repository root to rewrite it.
The capture is 3 s of a seat-mounted WT9011G4K at 1.6 kHz in standard framing (0x51,
0x52, 0x53 each tick) on a 5 Hz, 3 mm plate, tilted mounting, MEMS-like noise; then
damaged: a register reply and a time frame at the start, garbage bursts between frames,
flipped bytes inside some frames, one frame cut short, one tick dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from daq.wit.frames import encode_reply5f, encode_standard

RATE_HZ = 1600.0
SECONDS = 3.0
FREQ_HZ = 5.0
AMPLITUDE_M = 0.003
G = 9.80665
PATH = Path(__file__).resolve().parents[2] / "sample_data" / "capture_seat.wit"


@dataclass
class Capture:
    data: bytes
    #: (offset, frame bytes) of every frame left intact
    intact: list[tuple[int, bytes]] = field(default_factory=list)
    corrupted: int = 0  #: frames with a flipped byte
    truncated: int = 0
    dropped_ticks: int = 0


def make_capture(seed: int = 3) -> Capture:
    """Build the capture bytes and the record of what was done to them."""
    rng = np.random.default_rng(seed)
    n = int(RATE_HZ * SECONDS)
    t = np.arange(n) / RATE_HZ
    a_plate_g = -AMPLITUDE_M * (2 * np.pi * FREQ_HZ) ** 2 * np.sin(2 * np.pi * FREQ_HZ * t) / G
    tilt = np.deg2rad(8.0)
    acc_g = np.stack(
        [np.full(n, np.sin(tilt)), np.zeros(n), np.full(n, np.cos(tilt))], axis=1
    ) * (1.0 + a_plate_g[:, None])
    acc_g += rng.normal(0.0, 0.004, acc_g.shape)
    raw_acc = np.round(acc_g / 16.0 * 32768).astype(np.int64)
    temp = np.full((n, 1), 2731)
    raw_gyro = np.round(rng.normal(0.0, 0.05, (n, 3)) / 2000.0 * 32768).astype(np.int64)
    angle = np.array([0.0, 8.0, 37.0]) + rng.normal(0.0, 0.01, (n, 3))
    raw_angle = np.round(angle / 180.0 * 32768).astype(np.int64)

    pieces: list[tuple[bytes, bool]] = [(encode_reply5f(0x03, [0x0B, 0x09, 0, 0]), True)]
    t50 = bytes((0x55, 0x50, 26, 5, 17, 13, 45, 30, 250, 0))
    pieces.append((t50 + bytes((sum(t50) & 0xFF,)), True))
    cap = Capture(b"")
    drop = {int(n * 0.6)}
    flips = set(rng.choice(np.arange(10, n - 10), 6, replace=False).tolist())
    bursts = set(rng.choice(np.arange(10, n - 10), 5, replace=False).tolist())
    cut_short = int(n * 0.3)
    for i in range(n):
        if i in drop:
            cap.dropped_ticks += 1
            continue
        if i in bursts:
            junk = rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
            pieces.append((b"\x55" + junk + b"\x55\x51", False))  # lookalike header start
        for code, raw in ((0x51, np.c_[raw_acc, temp]), (0x52, np.c_[raw_gyro, temp]),
                          (0x53, np.c_[raw_angle, np.zeros((n, 1), np.int64)])):
            frame = encode_standard(code, raw[i : i + 1])
            if i in flips and code == 0x51:
                b = bytearray(frame)
                b[int(rng.integers(2, 11))] ^= 1 << int(rng.integers(0, 8))
                pieces.append((bytes(b), False))
                cap.corrupted += 1
            elif i == cut_short and code == 0x52:
                pieces.append((frame[:6], False))
                cap.truncated += 1
            else:
                pieces.append((frame, True))
    data = bytearray()
    for chunk, intact in pieces:
        if intact:
            cap.intact.append((len(data), chunk))
        data += chunk
    cap.data = bytes(data)
    return cap


if __name__ == "__main__":
    capture = make_capture()
    PATH.parent.mkdir(parents=True, exist_ok=True)
    PATH.write_bytes(capture.data)
    print(f"wrote {PATH} ({len(capture.data)} bytes, {len(capture.intact)} intact frames)")
