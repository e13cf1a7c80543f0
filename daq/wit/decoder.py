"""The streaming decoder of WIT bytes: frames, sample rows, register replies, counters.

Keep one ``Decoder`` per sensor stream: ``feed`` takes each read as it comes, frames cut by a
read boundary wait for the next one (``daq.wit.scan`` decides which bytes are frames), and any
split of a stream into reads decodes to the same frames and samples.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from daq.stream import SAMPLE_UNITS
from daq.wit import units
from daq.wit.frames import (
    FRAME_LEN,
    PKT_LEN,
    STD_LEN,
    TYPE_ACC,
    TYPE_ANGLE,
    TYPE_GYRO,
    TYPE_PACKET,
    TYPE_REPLY,
    TYPE_REPLY_BLE,
    Frames,
    Framing,
)
from daq.wit.scan import scan

_BLOCK = 16384  # frames per bincount block of a long read: temporaries of <= 128 KiB


@dataclass
class DecoderStats:
    """Running counters of a ``Decoder`` since it was made."""

    bytes_seen: int = 0
    bytes_skipped: int = 0  #: bytes not part of any valid frame
    checksum_errors: int = 0  #: standard-frame candidates whose SUM did not match
    frames_by_type: dict[int, int] = field(default_factory=dict)

    @property
    def frames(self) -> int:
        """Total valid frames."""
        return sum(self.frames_by_type.values())

    def as_dict(self) -> dict[str, object]:
        """The ``daq decode --stats`` JSON object."""
        return {
            "bytes": self.bytes_seen,
            "frames": self.frames,
            "by_type": {f"0x{t:02X}": n for t, n in sorted(self.frames_by_type.items())},
            "skipped_bytes": self.bytes_skipped,
            "checksum_errors": self.checksum_errors,
        }


@dataclass(frozen=True)
class RegisterReply:
    """A register read reply: consecutive 16-bit register values from ``first_register``.

    ``first_register`` is None for a serial 0x5F reply when the decoder was not told which
    read it answers (``Decoder.expect_read``).
    """

    first_register: int | None
    values: tuple[int, ...]
    offset: int  #: absolute stream offset of the reply frame, bytes


@dataclass
class Decoded:
    """What one ``Decoder.feed`` produced."""

    frames: Frames
    #: one row per acceleration-bearing frame (0x51, 0x61): ax, ay, az (g), and once the
    #: stream has carried them temp_c (degC), wx, wy, wz (deg/s), roll, pitch, yaw (deg),
    #: filled from the latest frame of their kind at or before the row (NaN before the first).
    samples: dict[str, NDArray[np.float32]]
    replies: list[RegisterReply]

    @property
    def n_samples(self) -> int:
        """Number of sample rows."""
        return int(self.samples["ax"].shape[0])


class Decoder:
    """Streaming decoder of WIT bytes (both framings); keep one per sensor stream."""

    def __init__(self, gyro_full_scale_dps: float = units.GYRO_FULL_SCALE_DPS_DEFAULT) -> None:
        self.gyro_full_scale_dps = float(gyro_full_scale_dps)
        self.stats = DecoderStats()
        self._carry = np.zeros(0, dtype=np.uint8)
        self._base = 0  # absolute stream offset of _carry[0]
        self._expected_read: int | None = None
        self._prev_std: bool | None = None  # framing of the last frame: standard or packet
        # Latest gyro / angle / temperature, carried across feeds for sample filling.
        self._last = {k: np.full(3, np.nan) for k in ("gyro", "angle", "temp")}
        self._seen: set[str] = set()

    def expect_read(self, reg: int | None) -> None:
        """Name the register a pending read asked for, so 0x5F replies can report it."""
        self._expected_read = reg

    def feed(self, data: bytes) -> Decoded:
        """Decode ``data`` appended to the stream; incomplete frames wait for the next feed."""
        self.stats.bytes_seen += len(data)
        return self._run(np.frombuffer(data, dtype=np.uint8), final=False)

    def feed_reads(self, reads: Sequence[bytes]) -> tuple[Decoded, NDArray[np.int64]]:
        """``feed`` of several reads at once (the decoder's cost is mostly per call), and how
        many sample rows each read completed: a sample is due at the read that brought its
        frame's last byte."""
        ends = self.stats.bytes_seen + np.cumsum([len(d) for d in reads], dtype=np.int64)
        dec = self.feed(b"".join(reads))
        if not dec.n_samples:
            return dec, np.zeros(len(reads), dtype=np.int64)
        f = dec.frames
        is_acc = (f.type == TYPE_ACC) | (f.type == TYPE_PACKET)
        frame_end = f.offset[is_acc] + np.where(f.type[is_acc] == TYPE_PACKET, PKT_LEN, STD_LEN)
        which = np.searchsorted(ends, frame_end, side="left")
        return dec, np.bincount(which, minlength=len(reads)).astype(np.int64)

    def flush(self) -> Decoded:
        """End of stream: decide what was waiting for more bytes (the rest counts as skipped)."""
        return self._run(np.zeros(0, dtype=np.uint8), final=True)

    def feed_frames(self, data: bytes, final: bool = False) -> Frames:
        """``feed`` (``final``: then ``flush``) for the frames and counters alone.

        No sample rows or register replies are made (``daq decode`` needs neither), so a
        decoder fed this way is for frames only: do not mix it with ``feed``.
        """
        self.stats.bytes_seen += len(data)
        return self._frames(np.frombuffer(data, dtype=np.uint8), final)[0]

    # ---- internals

    def _run(self, new: NDArray[np.uint8], final: bool) -> Decoded:
        frames, counts, lattice = self._frames(new, final)
        has_replies = bool(counts[TYPE_REPLY] or counts[TYPE_REPLY_BLE])
        replies = self._replies(frames) if has_replies else []
        samples = self._samples(frames.type, frames.words, counts, lattice)
        return Decoded(frames, samples, replies)

    def _frames(
        self, new: NDArray[np.uint8], final: bool
    ) -> tuple[Frames, NDArray[np.int64], tuple[int, int] | None]:
        """Scan the carried and new bytes: the frames, their counts by TYPE, the 0x51 lattice.

        The joined copy of the read, if any, is let go on return (the samples do not need it).
        """
        buf = np.concatenate((self._carry, new)) if self._carry.size else new
        sc = scan(buf, final, self._prev_std, self._base)
        types, words, cut = sc.types, sc.words, sc.cut
        if types.size:
            self._prev_std = bool(FRAME_LEN[types[-1]] == STD_LEN)
        self.stats.checksum_errors += sc.checksum_errors
        frames = Frames(sc.offsets, types, words, self.gyro_full_scale_dps)
        lattice = _acc_lattice(types)
        counts = _type_counts(types, lattice[1] if lattice is not None else 0)
        self.stats.bytes_skipped += int(cut - int(counts @ FRAME_LEN))
        by_type = self.stats.frames_by_type
        for t in np.flatnonzero(counts).tolist():
            by_type[t] = by_type.get(t, 0) + int(counts[t])
        self._carry = buf[cut:].copy()
        self._base += cut
        return frames, counts, lattice

    def _samples(
        self,
        types: NDArray[np.uint8],
        w: NDArray[np.int16],
        counts: NDArray[np.int64],
        lattice: tuple[int, int] | None,
    ) -> dict[str, NDArray[np.float32]]:
        """Sample rows of a feed; ``lattice``: ``_acc_lattice(types)``."""
        if lattice is not None and not counts[TYPE_PACKET]:
            return self._samples_periodic(w, types, *lattice)
        has_pkt = bool(counts[TYPE_PACKET])
        is_pkt = types == TYPE_PACKET
        is_acc = types == TYPE_ACC
        rows = np.flatnonzero(is_acc | is_pkt) if has_pkt else np.flatnonzero(is_acc)
        a = np.float32(units.ACC_FULL_SCALE_G / units.RAW_FULL_SCALE)
        out: dict[str, NDArray[np.float32]] = {
            name: w[rows, k].astype(np.float32) * a for k, name in enumerate(("ax", "ay", "az"))
        }
        g = self.gyro_full_scale_dps / units.RAW_FULL_SCALE
        d = units.ANGLE_FULL_SCALE_DEG / units.RAW_FULL_SCALE
        fills = (
            ("gyro", ("wx", "wy", "wz"), TYPE_GYRO, 3, g),
            ("angle", ("roll", "pitch", "yaw"), TYPE_ANGLE, 6, d),
            ("temp", ("temp_c",), TYPE_ACC, -1, units.TEMP_LSB_C),
        )
        for key, names, own_type, pkt_col, scale in fills:
            own = is_acc if own_type == TYPE_ACC else types == own_type
            with_pkt = pkt_col >= 0 and has_pkt
            src = np.flatnonzero(own | is_pkt) if with_pkt else np.flatnonzero(own)
            if src.size:
                self._seen.add(key)
            if key not in self._seen:
                continue
            # Source frame j is the latest one at or before a row that counts j + 1 sources
            # up to it; vals[0] holds the state of earlier feeds.
            latest = np.cumsum(own | is_pkt if with_pkt else own)[rows]
            col0 = 0 if pkt_col >= 0 else 3
            last = self._last[key]
            for k, name in enumerate(names):
                raw = w[src, col0 + k]  # 1-D gathers per column: far cheaper than 2-D ones
                if with_pkt:
                    raw = np.where(own[src], raw, w[src, pkt_col + k])
                vals = np.empty(src.shape[0] + 1)
                vals[0] = last[k]
                vals[1:] = raw * scale
                out[name] = vals[latest].astype(np.float32)
                last[k] = vals[-1]
        return {k: out[k] for k in SAMPLE_UNITS if k in out}

    def _samples_periodic(
        self, w: NDArray[np.int16], types: NDArray[np.uint8], r0: int, p: int
    ) -> dict[str, NDArray[np.float32]]:
        """``_samples`` of a feed whose frame types repeat with period ``p``, rows r0 + k p.

        Every row then finds its latest gyro / angle frame at the same distance behind it,
        so fixed-stride slices replace the searches of the general path (same values).
        """
        n = int(types.shape[0])
        n_rows = (n - 1 - r0) // p + 1
        a = np.float32(units.ACC_FULL_SCALE_G / units.RAW_FULL_SCALE)
        # The same arithmetic as ``_samples`` (float32 for acceleration, float64 rounded to
        # float32 for the rest), written straight into the output columns.
        out: dict[str, NDArray[np.float32]] = {
            name: np.multiply(w[r0::p, k], a, dtype=np.float32)
            for k, name in enumerate(("ax", "ay", "az"))
        }
        g = self.gyro_full_scale_dps / units.RAW_FULL_SCALE
        d = units.ANGLE_FULL_SCALE_DEG / units.RAW_FULL_SCALE
        fills = (
            ("gyro", ("wx", "wy", "wz"), TYPE_GYRO, 0, g),
            ("angle", ("roll", "pitch", "yaw"), TYPE_ANGLE, 0, d),
            ("temp", ("temp_c",), TYPE_ACC, 3, units.TEMP_LSB_C),
        )
        # The period ending at the second row, newest first: it holds every type of the feed.
        behind = types[r0 + 1 : r0 + p + 1][::-1]
        for key, names, own_type, col0, scale in fills:
            hits = np.flatnonzero(behind == own_type)
            if hits.size:
                self._seen.add(key)
            if key not in self._seen:
                continue
            last = self._last[key]
            if not hits.size:
                for k, name in enumerate(names):
                    out[name] = np.full(n_rows, last[k], dtype=np.float32)
                continue
            base = r0 - int(hits[0])  # source frame of row 0; below 0: from an earlier feed
            skip = 1 if base < 0 else 0
            # The feed's latest source frame, for the next feed: the last p frames hold every
            # type of the feed, nearest last. (Not simply base + a multiple of p: a type may
            # come more than once per period, and the feed may end between those frames.)
            final = n - 1 - types[n - p :][::-1].tolist().index(own_type)
            for k, name in enumerate(names):
                col = np.empty(n_rows, dtype=np.float32)
                col[:skip] = last[k]
                np.multiply(w[base + skip * p :: p, col0 + k][: n_rows - skip], scale,
                            out=col[skip:])
                out[name] = col
                last[k] = float(w[final, col0 + k]) * scale
        return {k: out[k] for k in SAMPLE_UNITS if k in out}

    def _replies(self, frames: Frames) -> list[RegisterReply]:
        m = (frames.type == TYPE_REPLY) | (frames.type == TYPE_REPLY_BLE)
        replies: list[RegisterReply] = []
        for i in np.flatnonzero(m).tolist():
            u = frames.words[i].view(np.uint16).tolist()
            off = int(frames.offset[i])
            if int(frames.type[i]) == TYPE_REPLY:
                replies.append(RegisterReply(self._expected_read, tuple(u[:4]), off))
                self._expected_read = None
            else:
                replies.append(RegisterReply(u[0], tuple(u[1:9]), off))
        return replies


def _type_counts(types: NDArray[np.uint8], period: int) -> NDArray[np.int64]:
    """Frames per TYPE byte (256 counts); ``period`` > 0: ``types`` repeat with it.

    A long repeating sequence is counted from one period, another block by block: bincount
    widens its input to intp, and a read-sized widened copy is a read's worth of pages.
    """
    if types.shape[0] <= _BLOCK:
        return np.bincount(types, minlength=256)
    if period:
        reps, rest = divmod(int(types.shape[0]), period)
        counts: NDArray[np.int64] = reps * np.bincount(types[:period], minlength=256)
        return counts + np.bincount(types[:rest], minlength=256)
    counts = np.zeros(256, dtype=np.int64)
    for a in range(0, int(types.shape[0]), _BLOCK):
        counts += np.bincount(types[a : a + _BLOCK], minlength=256)
    return counts


_MAX_PERIOD = 16  # frames per output tick that the periodic sample path looks for


def _acc_lattice(types: NDArray[np.uint8]) -> tuple[int, int] | None:
    """(first row, period) if the frame types repeat with the period of the 0x51 frames."""
    head = np.flatnonzero(types[: 2 * _MAX_PERIOD] == TYPE_ACC)
    if head.size < 2:
        return None
    r0, p = int(head[0]), int(head[1] - head[0])
    if not np.array_equal(types[p:], types[:-p]):
        return None
    return r0, p


def framing_of(data: bytes) -> Framing | None:
    """Which framing ``data`` carries: "standard" (11-byte), "packet" (20-byte) or None.

    Packets have no checksum, so a packet framing needs two back-to-back packets before it
    is believed; one checksummed standard frame suffices.
    """
    dec = Decoder()
    parts = [dec.feed(data).frames, dec.flush().frames]
    frames = Frames.concat(parts)
    lens = FRAME_LEN[frames.type]
    n_std = int(np.count_nonzero(lens == STD_LEN))
    po = frames.offset[lens == PKT_LEN]
    n_pkt = int(np.count_nonzero(np.diff(po) == PKT_LEN))
    if n_pkt == 0 and n_std == 0:
        return None
    return "packet" if n_pkt > n_std else "standard"
