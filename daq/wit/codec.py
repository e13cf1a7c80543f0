"""WIT codec of the WT9011G4K: a streaming, vectorised decoder and the frame encoders.

Two framings share the ``0x55`` header byte (see ``docs/witmotion.md``):

- 11-byte standard frames ``55 TYPE d0..d7 SUM`` (UART), TYPE 0x50-0x5A and 0x5F;
- 20-byte packets ``55 61`` + nine int16 and register replies ``55 71 regL regH`` + eight
  registers (BLE / USB-C). These carry no checksum, so only range checks guard them.

Resync follows the rule of ``docs/witmotion.md``: a candidate is a 0x55 followed by a known TYPE;
a valid candidate claims its bytes, an invalid one costs ONE byte. Where valid candidates
overlap (only in corrupted data) the one whose end lands on the start of another valid
frame ("anchored") wins, then a checksummed frame wins over an unchecked packet, then the
earlier one. That keeps an intact frame from being swallowed by lookalike garbage in front
of it. Every decision looks only forward, so any split of a stream into reads decodes to
the same frames; decisions that need bytes not yet received are carried to the next feed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from daq.stream import SAMPLE_UNITS
from daq.wit import units

if TYPE_CHECKING:
    import pandas as pd

HEADER = 0x55
STD_LEN = 11
PKT_LEN = 20

TYPE_TIME = 0x50
TYPE_ACC = 0x51
TYPE_GYRO = 0x52
TYPE_ANGLE = 0x53
TYPE_MAG = 0x54
TYPE_PORT = 0x55
TYPE_PRESSURE = 0x56
TYPE_LONLAT = 0x57
TYPE_GPS = 0x58
TYPE_QUAT = 0x59
TYPE_GSA = 0x5A
TYPE_REPLY = 0x5F
TYPE_PACKET = 0x61
TYPE_REPLY_BLE = 0x71

STANDARD_TYPES: tuple[int, ...] = (*range(0x50, 0x5B), TYPE_REPLY)
PACKET_TYPES: tuple[int, ...] = (TYPE_PACKET, TYPE_REPLY_BLE)

_FRAME_LEN = np.zeros(256, dtype=np.int64)
_FRAME_LEN[list(STANDARD_TYPES)] = STD_LEN
_FRAME_LEN[list(PACKET_TYPES)] = PKT_LEN

_N_WORDS = 9  # int16 words after the two header bytes of a 20-byte packet
_PITCH_LIMIT_RAW = int(units.PITCH_LIMIT_DEG / units.ANGLE_FULL_SCALE_DEG * units.RAW_FULL_SCALE)

Framing = Literal["standard", "packet"]
_T = TypeVar("_T", bound=np.generic)


# --------------------------------------------------------------------------- encoders


def encode_standard(type_code: int, raw: ArrayLike) -> bytes:
    """Encode 11-byte standard frames of one TYPE from raw int16 words, shape (N, 4)."""
    if type_code not in STANDARD_TYPES:
        raise ValueError(f"not a standard frame type: {type_code:#x}")
    words = np.asarray(raw, dtype=np.int64).reshape(-1, 4).astype(np.int16)
    n = words.shape[0]
    out = np.empty((n, STD_LEN), dtype=np.uint8)
    out[:, 0] = HEADER
    out[:, 1] = type_code
    out[:, 2:10] = words.astype("<i2").view(np.uint8).reshape(n, 8)
    out[:, 10] = (out[:, :10].sum(axis=1, dtype=np.int64) & 0xFF).astype(np.uint8)
    return out.tobytes()


def encode_packet61(raw: ArrayLike) -> bytes:
    """Encode 20-byte ``55 61`` packets from raw int16, shape (N, 9).

    Word order: ax ay az wx wy wz roll pitch yaw.
    """
    words = np.asarray(raw, dtype=np.int64).reshape(-1, _N_WORDS).astype(np.int16)
    n = words.shape[0]
    out = np.empty((n, PKT_LEN), dtype=np.uint8)
    out[:, 0] = HEADER
    out[:, 1] = TYPE_PACKET
    out[:, 2:] = words.astype("<i2").view(np.uint8).reshape(n, 18)
    return out.tobytes()


def encode_reply5f(first_reg: int, values4: ArrayLike) -> bytes:
    """Encode a serial register-read reply (0x5F) holding four registers from ``first_reg``.

    The frame itself does not name ``first_reg`` (the host knows what it asked for); the
    argument is kept so callers state which registers they answer.
    """
    vals = np.asarray(values4, dtype=np.int64).reshape(4) & 0xFFFF
    del first_reg
    return encode_standard(TYPE_REPLY, vals.astype(np.uint16).view(np.int16).reshape(1, 4))


def encode_reply71(reg: int, values8: ArrayLike) -> bytes:
    """Encode a BLE register-read reply ``55 71 regL regH`` + eight registers from ``reg``."""
    vals = np.asarray(values8, dtype=np.int64).reshape(8) & 0xFFFF
    words = np.concatenate(([reg & 0xFFFF], vals)).astype("<u2")
    return bytes((HEADER, TYPE_REPLY_BLE)) + words.tobytes()


# --------------------------------------------------------------------------- results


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


#: Frame table columns by frame type, in table order.
TYPE_COLUMNS: dict[int, tuple[str, ...]] = {
    TYPE_TIME: ("year", "month", "day", "hour", "minute", "second", "ms"),
    TYPE_ACC: ("ax", "ay", "az", "temp_c"),
    TYPE_GYRO: ("wx", "wy", "wz", "gyro_d3"),
    TYPE_ANGLE: ("roll", "pitch", "yaw", "version"),
    TYPE_MAG: ("hx", "hy", "hz", "temp_c"),
    TYPE_PORT: ("port0", "port1", "port2", "port3"),
    TYPE_PRESSURE: ("pressure_pa", "height_m"),
    TYPE_LONLAT: ("lon_deg", "lat_deg"),
    TYPE_GPS: ("gps_height_m", "gps_yaw_deg", "gps_speed_kmh"),
    TYPE_QUAT: ("q0", "q1", "q2", "q3"),
    TYPE_GSA: ("sats", "pdop", "hdop", "vdop"),
    TYPE_REPLY: ("r0", "r1", "r2", "r3"),
    TYPE_PACKET: ("ax", "ay", "az", "wx", "wy", "wz", "roll", "pitch", "yaw"),
    TYPE_REPLY_BLE: ("reg", "r0", "r1", "r2", "r3", "r4", "r5", "r6", "r7"),
}

_COLUMN_ORDER: tuple[str, ...] = (
    "ax", "ay", "az", "temp_c", "wx", "wy", "wz", "gyro_d3", "roll", "pitch", "yaw", "version",
    "q0", "q1", "q2", "q3", "hx", "hy", "hz", "port0", "port1", "port2", "port3",
    "pressure_pa", "height_m", "lon_deg", "lat_deg", "gps_height_m", "gps_yaw_deg",
    "gps_speed_kmh", "sats", "pdop", "hdop", "vdop",
    "year", "month", "day", "hour", "minute", "second", "ms",
    "reg", "r0", "r1", "r2", "r3", "r4", "r5", "r6", "r7",
)


@dataclass
class Frames:
    """Every valid frame of one feed, kept raw; physical values are computed on demand."""

    offset: NDArray[np.int64]  #: absolute stream offset of each frame's first byte
    type: NDArray[np.uint8]
    #: (N, 9) int16 payload words (standard frames use the first 4); row- or column-major
    words: NDArray[np.int16]
    gyro_full_scale_dps: float = units.GYRO_FULL_SCALE_DPS_DEFAULT

    def __len__(self) -> int:
        return int(self.offset.shape[0])

    @classmethod
    def concat(cls, parts: list[Frames]) -> Frames:
        """Join the frames of consecutive feeds."""
        fs = parts[0].gyro_full_scale_dps if parts else units.GYRO_FULL_SCALE_DPS_DEFAULT
        if not parts:
            return _empty_frames(fs)
        return cls(
            np.concatenate([p.offset for p in parts]),
            np.concatenate([p.type for p in parts]),
            np.concatenate([p.words for p in parts]),
            fs,
        )

    def values(self) -> dict[str, NDArray[np.float64]]:
        """Physical values by column (NaN where a frame's type has no such value)."""
        n = len(self)
        present = set(np.unique(self.type).tolist())
        names = [c for c in _COLUMN_ORDER if any(c in TYPE_COLUMNS[t] for t in present)]
        cols = {c: np.full(n, np.nan) for c in names}
        w = self.words.astype(np.float64)
        u = self.words.view(np.uint16).astype(np.float64)
        fs = self.gyro_full_scale_dps
        for t in present:
            m = self.type == t
            for name, v in _physical(t, w[m], u[m], fs).items():
                cols[name][m] = v
        return cols

    def to_pandas(self) -> pd.DataFrame:
        """The ``daq decode`` table: offset, type as "0x51", then physical columns."""
        import pandas as pd

        table: dict[str, object] = {
            "offset": self.offset,
            "type": [f"0x{t:02X}" for t in self.type.tolist()],
        }
        table.update(self.values())
        return pd.DataFrame(table)


def _physical(
    t: int, w: NDArray[np.float64], u: NDArray[np.float64], gyro_fs_dps: float
) -> dict[str, NDArray[np.float64]]:
    """Physical columns of frames of type ``t`` from signed (w) and unsigned (u) words."""
    a = units.ACC_FULL_SCALE_G / units.RAW_FULL_SCALE
    g = gyro_fs_dps / units.RAW_FULL_SCALE
    d = units.ANGLE_FULL_SCALE_DEG / units.RAW_FULL_SCALE

    def i32(lo: int) -> NDArray[np.float64]:
        out: NDArray[np.float64] = u[:, lo] + w[:, lo + 1] * 65536.0
        return out

    if t == TYPE_ACC:
        return {"ax": w[:, 0] * a, "ay": w[:, 1] * a, "az": w[:, 2] * a,
                "temp_c": w[:, 3] * units.TEMP_LSB_C}
    if t == TYPE_GYRO:
        return {"wx": w[:, 0] * g, "wy": w[:, 1] * g, "wz": w[:, 2] * g, "gyro_d3": w[:, 3]}
    if t == TYPE_ANGLE:
        return {"roll": w[:, 0] * d, "pitch": w[:, 1] * d, "yaw": w[:, 2] * d,
                "version": u[:, 3]}
    if t == TYPE_PACKET:
        return {"ax": w[:, 0] * a, "ay": w[:, 1] * a, "az": w[:, 2] * a,
                "wx": w[:, 3] * g, "wy": w[:, 4] * g, "wz": w[:, 5] * g,
                "roll": w[:, 6] * d, "pitch": w[:, 7] * d, "yaw": w[:, 8] * d}
    if t == TYPE_MAG:
        return {"hx": w[:, 0], "hy": w[:, 1], "hz": w[:, 2], "temp_c": w[:, 3] * units.TEMP_LSB_C}
    if t == TYPE_PORT:
        return {f"port{k}": u[:, k] for k in range(4)}
    if t == TYPE_PRESSURE:
        return {"pressure_pa": i32(0), "height_m": i32(2) / 100.0}
    if t == TYPE_LONLAT:
        # NMEA ddmm.mmmmm scaled by 1e5: degrees are the part above 1e7, minutes the rest.
        lon, lat = i32(0), i32(2)
        return {"lon_deg": np.trunc(lon / 1e7) + np.fmod(lon, 1e7) / 1e5 / 60.0,
                "lat_deg": np.trunc(lat / 1e7) + np.fmod(lat, 1e7) / 1e5 / 60.0}
    if t == TYPE_GPS:
        return {"gps_height_m": w[:, 0] / 10.0, "gps_yaw_deg": w[:, 1] / 100.0,
                "gps_speed_kmh": i32(2) / 1000.0}
    if t == TYPE_QUAT:
        return {f"q{k}": w[:, k] / units.RAW_FULL_SCALE for k in range(4)}
    if t == TYPE_GSA:
        # DOPs are sent in hundredths, as in WitMotion's SDK.
        return {"sats": w[:, 0], "pdop": w[:, 1] / 100.0, "hdop": w[:, 2] / 100.0,
                "vdop": w[:, 3] / 100.0}
    if t == TYPE_TIME:
        lo, hi = u.astype(np.int64) & 0xFF, u.astype(np.int64) >> 8
        return {"year": (lo[:, 0] + 2000).astype(np.float64), "month": hi[:, 0].astype(np.float64),
                "day": lo[:, 1].astype(np.float64), "hour": hi[:, 1].astype(np.float64),
                "minute": lo[:, 2].astype(np.float64), "second": hi[:, 2].astype(np.float64),
                "ms": u[:, 3]}
    if t == TYPE_REPLY:
        return {f"r{k}": u[:, k] for k in range(4)}
    if t == TYPE_REPLY_BLE:
        return {"reg": u[:, 0], **{f"r{k}": u[:, k + 1] for k in range(8)}}
    return {}


def _empty_frames(gyro_fs_dps: float) -> Frames:
    return Frames(
        np.zeros(0, np.int64), np.zeros(0, np.uint8), np.zeros((0, _N_WORDS), np.int16), gyro_fs_dps
    )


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


# --------------------------------------------------------------------------- decoder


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

    def flush(self) -> Decoded:
        """End of stream: decide what was waiting for more bytes (the rest counts as skipped)."""
        return self._run(np.zeros(0, dtype=np.uint8), final=True)

    # ---- internals

    def _run(self, new: NDArray[np.uint8], final: bool) -> Decoded:
        buf = np.concatenate((self._carry, new)) if self._carry.size else new
        sc = _scan(buf, final, self._prev_std, self._base)
        types, words, cut = sc.types, sc.words, sc.cut
        if types.size:
            self._prev_std = bool(_FRAME_LEN[types[-1]] == STD_LEN)
        self.stats.checksum_errors += sc.checksum_errors
        frames = Frames(sc.offsets, types, words, self.gyro_full_scale_dps)
        lattice = _acc_lattice(types)
        counts = _type_counts(types, lattice[1] if lattice is not None else 0)
        self.stats.bytes_skipped += int(cut - int(counts @ _FRAME_LEN))
        by_type = self.stats.frames_by_type
        for t in np.flatnonzero(counts).tolist():
            by_type[t] = by_type.get(t, 0) + int(counts[t])
        self._carry = buf[cut:].copy()
        self._base += cut
        del buf, sc  # a joined copy of the read, if any, is not needed for the samples
        has_replies = bool(counts[TYPE_REPLY] or counts[TYPE_REPLY_BLE])
        replies = self._replies(frames) if has_replies else []
        return Decoded(frames, self._samples(types, words, counts, lattice), replies)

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


@dataclass
class _Scan:
    offsets: NDArray[np.int64]  #: sorted stream offsets of the accepted frames
    types: NDArray[np.uint8]  #: their TYPE bytes
    words: NDArray[np.int16]  #: (N, 9) payload words of the accepted frames
    cut: int  #: bytes from here on are undecided and go to the next feed
    checksum_errors: int  #: failed standard candidates before ``cut`` outside any frame


def _strided(buf: NDArray[np.uint8], dtype: str, offset: int, size: int) -> NDArray[np.void]:
    """One ``dtype`` item starting at every byte ``offset + i`` of ``buf``, i < n - size + 1.

    Gathering items of such an overlapping view is one small memcpy per item: far cheaper
    than 2-D fancy indexing of a sliding window.
    """
    n = max(int(buf.shape[0]) - size + 1, 0)
    view: NDArray[np.void] = np.ndarray(
        shape=(n,), dtype=dtype, buffer=buf, offset=offset if n else 0, strides=(1,)
    )
    return view


# Byte-lane masks for summing the eight payload bytes of a frame held in one uint64.
_LANES8 = np.uint64(0x00FF00FF00FF00FF)
_SUM16 = np.uint64(0x0001000100010001)


def _sum_byte(payload: NDArray[np.uint64], type_byte: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """SUM byte of standard frames from their payloads (one uint64 each) and TYPE bytes."""
    # Add byte pairs into four 16-bit lanes (<= 510 each), then all lanes into the top lane
    # with one multiply: the sum of the eight payload bytes, without carries between lanes.
    # An aligned copy first (payload is often a strided view of the stream), then in-place
    # steps: fewer fresh temporaries (page faults cost as much as the arithmetic).
    total = payload.astype(np.uint64)
    odd = total >> np.uint64(8)
    total &= _LANES8
    odd &= _LANES8
    total += odd
    total *= _SUM16
    total >>= np.uint64(48)
    out: NDArray[np.uint8] = total.astype(np.uint8)
    out += type_byte  # the rest of the sum in uint8, which wraps like the SUM byte
    out += np.uint8(HEADER)
    return out


def _checksum_ok(
    buf: NDArray[np.uint8], s: NDArray[np.int64]
) -> tuple[NDArray[np.bool_], NDArray[np.uint64]]:
    """SUM check of standard candidates at ``s``, and their payloads as one uint64 each."""
    payload: NDArray[np.uint64] = _strided(buf, "<u8", 2, STD_LEN)[s].view(np.uint64)
    ok: NDArray[np.bool_] = _sum_byte(payload, buf[s + 1]) == buf[s + 10]
    return ok, payload


def _packet_ok(buf: NDArray[np.uint8], p: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Range checks of 20-byte candidates at ``p`` (they carry no checksum)."""
    rp = _strided(buf, f"V{PKT_LEN}", 0, PKT_LEN)[p].view(np.uint8).reshape(-1, PKT_LEN)
    # Acceleration and roll/yaw fill the whole int16 range, so the checks left are
    # |pitch| <= 90 deg for 0x61 and a register address below 0x100 for 0x71.
    pitch = rp[:, 16].astype(np.int32) | (rp[:, 17].astype(np.int8).astype(np.int32) << 8)
    ok: NDArray[np.bool_] = np.where(
        rp[:, 1] == TYPE_PACKET, np.abs(pitch) <= _PITCH_LIMIT_RAW, rp[:, 3] == 0
    )
    return ok


@dataclass
class _Clusters:
    """Valid candidates that overlap others, kept compact: only these need resolving.

    ``idx`` indexes the valid candidates around every overlap (sorted); ``first`` tells which
    of them opens a cluster; ``multi`` which of them belong to a cluster of two or more.
    """

    idx: NDArray[np.int64]
    first: NDArray[np.bool_]
    multi: NDArray[np.bool_]  #: over all valid candidates

    @classmethod
    def find(cls, vs: NDArray[np.int64], lens: NDArray[np.uint8]) -> _Clusters | None:
        """Clusters of the valid candidates starting at ``vs``, ``lens`` bytes long."""
        # Any overlap shows between neighbours (if i overlaps j > i, so does i + 1), and a
        # frame spans at most PKT_LEN positions, so clusters lie within PKT_LEN candidates
        # of a neighbour overlap: the clean stretches between them are never looked at.
        ov = _neighbour_overlaps(vs, lens)
        if not ov.size:
            return None
        win = (ov[:, None] + np.arange(-PKT_LEN, PKT_LEN + 2)).ravel()
        idx = np.unique(win[(win >= 0) & (win < vs.shape[0])])
        runmax = np.maximum.accumulate(vs[idx] + lens[idx])
        first = np.concatenate(([True], vs[idx[1:]] >= runmax[:-1]))
        in_multi = ~first
        in_multi[:-1] |= ~first[1:]
        multi = np.zeros(vs.shape[0], dtype=bool)
        multi[idx[in_multi]] = True
        return cls(idx, first, multi)

    def start_of(self, i: int) -> int:
        """Index of the first candidate of the cluster holding candidate ``i``."""
        if not self.multi[i]:
            return i
        k = int(np.searchsorted(self.idx, i))
        return int(self.idx[np.flatnonzero(self.first[: k + 1])[-1]])


def _neighbour_overlaps(vs: NDArray[np.int64], lens: NDArray[np.uint8]) -> NDArray[np.int64]:
    """Indices i at which candidate i + 1 starts before candidate i ends.

    Block by block: a read-sized temporary would grow the heap by a read's worth of fresh
    pages, which cost more to fault in than the comparison itself.
    """
    last = int(vs.shape[0]) - 1  # the last candidate has no next one
    parts = []
    for a in range(0, last, _BLOCK):
        b = min(a + _BLOCK, last)
        parts.append(a + np.flatnonzero(vs[a + 1 : b + 1] - vs[a:b] < lens[a:b]))
    if len(parts) < 2:
        return parts[0] if parts else _NO_POS
    return np.concatenate(parts)


def _last_true_before(mask: NDArray[np.bool_], i: int) -> int:
    """Largest j < i with mask[j], or -1; looks back in growing windows (usually one)."""
    hi, step = i, 64
    while hi > 0:
        lo = max(0, hi - step)
        hits = np.flatnonzero(mask[lo:hi])
        if hits.size:
            return lo + int(hits[-1])
        hi, step = lo, step * 4
    return -1


_MIN_RUN = 8  # frames: a shorter lattice is not worth leaving the careful path for
_WINDOW = 2048  # bytes of careful scanning before trying the lattice again
_BLOCK = 16384  # frames per block of lattice checks: temporaries of <= 128 KiB


_NO_POS = np.zeros(0, dtype=np.int64)  # no positions (empty: nothing can write into it)


# Whether the header and TYPE bytes, read as one little-endian uint16, open a frame of
# the given length: one table look-up per frame instead of several comparisons.
_HEAD_OK: dict[int, NDArray[np.bool_]] = {
    ln: np.zeros(1 << 16, dtype=bool) for ln in (STD_LEN, PKT_LEN)
}
for _t in (*STANDARD_TYPES, *PACKET_TYPES):
    _HEAD_OK[int(_FRAME_LEN[_t])][HEADER | _t << 8] = True
del _t


def _lattice_ok(buf: NDArray[np.uint8], pos: int, m: int, length: int) -> NDArray[np.bool_]:
    """Validity of the ``m`` back-to-back frames of ``length`` bytes from ``pos``.

    Strided views of the rows and a table look-up: this is the cost of a clean stream.
    """
    rows = buf[pos : pos + m * length].reshape(m, length)
    head = np.ndarray(shape=(m,), dtype="<u2", buffer=buf, offset=pos, strides=(length,))
    ok: NDArray[np.bool_] = np.take(_HEAD_OK[length], head)
    if length == STD_LEN:
        payload: NDArray[np.uint64] = np.ndarray(
            shape=(m,), dtype="<u8", buffer=buf, offset=pos + 2, strides=(length,)
        )
        ok &= _sum_byte(payload, rows[:, 1]) == rows[:, 10]
    else:
        pitch = rows[:, 16].astype(np.int32) | (rows[:, 17].view(np.int8).astype(np.int32) << 8)
        in_range: NDArray[np.bool_] = np.where(
            rows[:, 1] == TYPE_PACKET, np.abs(pitch) <= _PITCH_LIMIT_RAW, rows[:, 3] == 0
        )
        ok &= in_range
    return ok


def _lattice_run(buf: NDArray[np.uint8], pos: int, length: int) -> tuple[int, NDArray[np.int64]]:
    """Number of valid back-to-back frames from ``pos``, and the 0x55 bytes inside them.

    The second result holds the positions of every 0x55 byte within those frames except
    their own headers: the only other places a candidate can start. Blocks grow from 256
    frames (short runs stay cheap) to at most ``_BLOCK`` frames, so every temporary stays
    small and cache-resident: fresh large arrays cost more in page faults than in compute.
    """
    total, block = 0, 256
    avail = (int(buf.shape[0]) - pos) // length
    inner: list[NDArray[np.int64]] = []
    while total < avail:
        m = min(block, avail - total)
        at = pos + total * length
        ok = _lattice_ok(buf, at, m, length)
        good = m if ok.all() else int(np.argmin(ok))
        is_hdr = buf[at : at + good * length] == HEADER
        is_hdr[::length] = False  # the lattice headers themselves, validated above
        inner.append(np.flatnonzero(is_hdr) + at)
        total += good
        if good < m:
            break
        block = min(block * 4, _BLOCK)
    if len(inner) < 2:
        return total, inner[0] if inner else _NO_POS
    return total, np.concatenate(inner)


@dataclass
class _Found:
    """Valid candidates of a stretch of the buffer, and its standard ones that failed SUM."""

    starts: NDArray[np.int64]
    lens: NDArray[np.uint8]  #: 11 or 20: a small type keeps this cheap
    bad_sum: NDArray[np.int64]


def _careful(buf: NDArray[np.uint8], hdr: NDArray[np.int64]) -> _Found:
    """Validate the 0x55 positions ``hdr`` one by one (by gathers)."""
    n = int(buf.shape[0])
    hdr = hdr[hdr < n - 1]
    flen = _FRAME_LEN[buf[hdr + 1]]
    keep = (flen > 0) & (hdr + flen <= n)
    cand, clen = hdr[keep], flen[keep]
    std = clen == STD_LEN
    s = cand[std]
    sum_ok, _ = _checksum_ok(buf, s)
    valid = np.empty(cand.shape[0], dtype=bool)
    valid[std] = sum_ok
    valid[~std] = _packet_ok(buf, cand[~std])
    return _Found(cand[valid], clen[valid].astype(np.uint8), s[~sum_ok])


def _with_lattice(inside: _Found, pos: int, run: int, length: int) -> _Found:
    """``inside`` (valid candidates starting within the lattice frames, never on one of their
    headers) merged in order with the ``run`` lattice frames of ``length`` bytes from ``pos``.
    """
    k = int(inside.starts.shape[0])
    total = run + k
    lens = np.full(total, length, dtype=np.uint8)
    if not k:
        return _Found(np.arange(pos, pos + run * length, length), lens, inside.bad_sum)
    # Candidate j lands in slot j + (number of lattice frames starting before it).
    slot = (inside.starts - pos) // length + 1 + np.arange(k)
    lens[slot] = inside.lens

    def value(j: NDArray[np.int64]) -> NDArray[np.int64]:
        """The start that belongs in slots ``j``: a candidate's own, or its lattice frame's."""
        c = np.searchsorted(slot, j)  # candidates in slots before j
        own = slot[np.minimum(c, k - 1)] == j
        return np.where(own, inside.starts[np.minimum(c, k - 1)], pos + length * (j - c))

    # Write the differences between neighbouring starts, then sum them up in place: one
    # array, no lattice copy to insert into. Neighbouring lattice frames differ by
    # ``length``; only the slots at and just after each candidate differ otherwise.
    starts = np.full(total, length, dtype=np.int64)
    starts[0] = pos  # slot 0 is the first lattice frame: candidates start after it
    odd = np.union1d(slot, slot + 1)
    odd = odd[odd < total]
    starts[odd] = value(odd) - value(odd - 1)
    np.cumsum(starts, out=starts)
    return _Found(starts, lens, inside.bad_sum)


def _find(buf: NDArray[np.uint8]) -> _Found:
    """Every valid complete candidate in ``buf``, found stretch by stretch.

    Candidates are defined by position alone, so splitting the buffer into stretches finds
    exactly the same set: lattice stretches (clean frames back to back) are validated with
    strided views, and only the 0x55 bytes inside their payloads, and the broken stretches,
    take the careful path.
    """
    n = int(buf.shape[0])
    parts: list[_Found] = []
    pos = 0
    while pos < n - 1:
        length = int(_FRAME_LEN[buf[pos + 1]]) if buf[pos] == HEADER else 0
        run, inner = _lattice_run(buf, pos, length) if length else (0, _NO_POS)
        if run >= _MIN_RUN:
            end = pos + run * length
            # The lattice headers themselves are already validated.
            parts.append(_with_lattice(_careful(buf, inner), pos, run, length))
            pos = end
            continue
        end = min(n, pos + _WINDOW)
        hdr = pos + np.flatnonzero(buf[pos:end] == HEADER)
        f = _careful(buf, hdr)
        if not (f.starts.size or f.bad_sum.size):
            pos = end  # nothing here (typically the partial frame at the end of a read)
            continue
        # Go back to the lattice at the first valid frame after the break that starts one.
        for h in f.starts[f.starts > pos][:8].tolist():
            ln = int(_FRAME_LEN[buf[h + 1]])
            if h + _MIN_RUN * ln <= n and _lattice_ok(buf, h, _MIN_RUN, ln).all():
                end = h
                keep = f.starts < h
                f = _Found(f.starts[keep], f.lens[keep], f.bad_sum[f.bad_sum < h])
                break
        parts.append(f)
        pos = end
    if len(parts) == 1:
        return parts[0]
    if not parts:
        empty = np.zeros(0, dtype=np.int64)
        return _Found(empty, np.zeros(0, dtype=np.uint8), empty)
    return _Found(
        np.concatenate([p.starts for p in parts]),
        np.concatenate([p.lens for p in parts]),
        np.concatenate([p.bad_sum for p in parts]),
    )


def _scan(buf: NDArray[np.uint8], final: bool, prev_std: bool | None, base: int) -> _Scan:
    """Find and validate candidate frames in ``buf`` and pick the frames (see module doc).

    ``base`` is the stream offset of ``buf[0]``. The clean case (frames back to back, no
    valid candidates overlapping) costs a few vectorised passes; the cluster rules run only
    on the few candidates around overlaps.
    """
    buf = np.ascontiguousarray(buf)
    n = int(buf.shape[0])
    cut = n
    if not final and n:
        if buf[n - 1] == HEADER:
            cut = n - 1  # the TYPE byte has not arrived yet
        # Only the last PKT_LEN bytes can hold a candidate that runs past the end.
        lo = max(0, n - PKT_LEN)
        th = lo + np.flatnonzero(buf[lo : n - 1] == HEADER)
        tl = _FRAME_LEN[buf[th + 1]]
        short = th[(tl > 0) & (th + tl > n)]
        if short.size:
            cut = min(cut, int(short[0]))
    found = _find(buf)
    vs = found.starts  # candidate i spans vs[i] .. vs[i] + found.lens[i]

    cl = _Clusters.find(vs, found.lens)
    if not final:
        while True:
            # An overlap with undecided bytes, or an anchor not yet known, must wait. Only
            # frames starting within PKT_LEN of the cut can reach it.
            lo = int(np.searchsorted(vs, cut - PKT_LEN))
            hi = int(np.searchsorted(vs, cut))
            tail = vs[lo:hi] + found.lens[lo:hi]
            bad = tail > cut
            if cl is not None:
                bad |= cl.multi[lo:hi] & (tail >= cut)
            if not bad.any():
                break
            first = lo + int(np.flatnonzero(bad)[0])
            cut = int(vs[cl.start_of(first) if cl is not None else first])
    n_live = int(np.searchsorted(vs, cut))
    starts, lens = vs[:n_live], found.lens[:n_live]
    if cl is not None:
        accepted = ~cl.multi[:n_live]
        _resolve_clusters(vs, found.lens, cl, n_live, n, final, prev_std, accepted)
        starts, lens = _compact(starts, accepted), _compact(lens, accepted)
    bad_sum = found.bad_sum
    del found, vs  # from here on only the accepted frames matter: free the rest early

    lattice = _back_to_back(starts, lens)
    words = _words(buf, starts, lens, lattice)
    if lattice:
        s0 = int(starts[0]) + 1
        types = buf[s0 : s0 + starts.shape[0] * STD_LEN : STD_LEN].copy()
    else:
        types = buf[starts + 1]

    bad_pos = bad_sum[bad_sum < cut]
    if bad_pos.size and starts.size:
        k = np.maximum(np.searchsorted(starts, bad_pos, side="right") - 1, 0)
        covered = (starts[k] <= bad_pos) & (bad_pos < starts[k] + lens[k])
        bad_pos = bad_pos[~covered]
    # The arrays of ``_find`` belong to this scan alone, so the starts (a slice or a copy
    # of them) can become the stream offsets in place: one large array fewer.
    starts += base
    return _Scan(starts, types, words, cut, int(bad_pos.size))


_MAX_MOVES = 64  # dropped entries up to which _compact moves slices rather than gathering


def _compact(a: NDArray[_T], keep: NDArray[np.bool_]) -> NDArray[_T]:
    """``a[keep]``, moved down within ``a`` itself when only a few entries go.

    ``a`` is spent afterwards. A read's candidates are typically all kept but a handful of
    lookalikes inside payloads, so this spares a second copy of the read's largest array.
    """
    if a.shape[0] <= _BLOCK:
        return a[keep]  # small: one gather is quicker, and no large copy to spare
    drop = np.flatnonzero(~keep).tolist()
    if len(drop) > _MAX_MOVES:
        return a[keep]
    if not drop:
        return a
    w = drop[0]  # entries before the first dropped one stay where they are
    for lo, hi in zip(drop, [*drop[1:], int(a.shape[0])], strict=True):
        # The stretch between two dropped entries slides down over the gap (numpy handles
        # the overlap of the two slices).
        a[w : w + hi - lo - 1] = a[lo + 1 : hi]
        w += hi - lo - 1
    return a[:w]


def _back_to_back(starts: NDArray[np.int64], lens: NDArray[np.uint8]) -> bool:
    """Whether the accepted frames are two or more standard frames back to back."""
    n = int(starts.shape[0])
    # Accepted frames never overlap and are at least STD_LEN long, so frames (n - 1) * 11
    # bytes apart from first to last are back to back, and all but the last are standard.
    return n > 1 and int(starts[-1] - starts[0]) == (n - 1) * STD_LEN and int(lens[-1]) == STD_LEN


def _words(
    buf: NDArray[np.uint8], starts: NDArray[np.int64], lens: NDArray[np.uint8], lattice: bool
) -> NDArray[np.int16]:
    """(N, 9) int16 payload words of the accepted frames (standard frames fill 4).

    ``lattice``: the frames are standard ones back to back (``_back_to_back``).
    """
    n = int(starts.shape[0])
    if lattice:
        # Column-major, so the five columns a standard frame leaves at zero are whole pages
        # of a fresh zeroed allocation that nothing touches (page faults are the dearest
        # part of a large read); the used ones are one strided copy from the stream.
        col_major: NDArray[np.int16] = np.zeros((n, _N_WORDS), dtype=np.int16, order="F")
        col_major[:, :4] = np.ndarray(
            shape=(n, 4), dtype="<i2", buffer=buf, offset=int(starts[0]) + 2,
            strides=(STD_LEN, 2),
        )
        return col_major
    words: NDArray[np.int16] = np.zeros((n, _N_WORDS), dtype=np.int16)
    # A standard payload (4 words) is one 8-byte store at the start of its 18-byte row.
    dst = np.ndarray(shape=(n,), dtype="<u8", buffer=words, strides=(2 * _N_WORDS,))
    is_std = lens == STD_LEN
    payload = _strided(buf, "<u8", 2, STD_LEN)
    if is_std.all():
        dst[:] = payload[starts].view(np.uint64)
    else:
        dst[is_std] = payload[starts[is_std]].view(np.uint64)
        rp = _strided(buf, f"V{PKT_LEN - 2}", 2, PKT_LEN)[starts[~is_std]]
        words[~is_std] = rp.view("<i2").reshape(-1, _N_WORDS)
    return words


def _resolve_clusters(
    vs: NDArray[np.int64],
    lens: NDArray[np.uint8],
    cl: _Clusters,
    n_live: int,
    n: int,
    final: bool,
    prev_std: bool | None,
    accepted: NDArray[np.bool_],
) -> None:
    """Pick frames among overlapping valid candidates (rare: corrupted data only).

    Preference, strongest first: the framing of the last accepted frame (a device sends
    one framing), anchored (ends where another valid frame starts), checksummed, earlier.
    ``accepted`` (over the ``n_live`` candidates before the cut) holds the lone frames on
    entry and gets the picks.
    """
    in_todo = cl.multi[cl.idx] & (cl.idx < n_live)
    idx_all = cl.idx[in_todo]
    if not idx_all.size:
        return
    e = vs[idx_all] + lens[idx_all]
    k = np.minimum(np.searchsorted(vs, e), vs.shape[0] - 1)
    anchored = ((vs[k] == e) | (final & (e == n))).tolist()
    checked = lens[idx_all] == STD_LEN
    chk = dict(zip(idx_all.tolist(), checked.tolist(), strict=True))
    end = dict(zip(idx_all.tolist(), e.tolist(), strict=True))
    cluster_of = np.cumsum(cl.first)[in_todo]
    last_cluster_pick = -1
    bounds = np.flatnonzero(np.diff(cluster_of)) + 1
    for sel_arr in np.split(np.arange(idx_all.shape[0]), bounds):
        sel = sel_arr.tolist()
        idx = idx_all[sel_arr].tolist()
        # Picks of earlier clusters are <= last_cluster_pick, so seeing them is harmless.
        before = max(_last_true_before(accepted, idx[0]), last_cluster_pick)
        framing = (int(lens[before]) == STD_LEN) if before >= 0 else prev_std
        score = {
            i: 4 * (chk[i] == framing) + 2 * anchored[m] + chk[i]
            for i, m in zip(idx, sel, strict=True)
        }
        claimed = -1
        for j, i in enumerate(idx):
            if vs[i] < claimed:
                continue
            rivals = [q for q in idx[j + 1 :] if vs[q] < end[i]]
            if any(score[q] > score[i] for q in rivals):
                continue  # advance: a better frame starts inside this one
            accepted[i] = True
            claimed = end[i]
            last_cluster_pick = i


def framing_of(data: bytes) -> Framing | None:
    """Which framing ``data`` carries: "standard" (11-byte), "packet" (20-byte) or None.

    Packets have no checksum, so a packet framing needs two back-to-back packets before it
    is believed; one checksummed standard frame suffices.
    """
    dec = Decoder()
    parts = [dec.feed(data).frames, dec.flush().frames]
    frames = Frames.concat(parts)
    lens = _FRAME_LEN[frames.type]
    n_std = int(np.count_nonzero(lens == STD_LEN))
    po = frames.offset[lens == PKT_LEN]
    n_pkt = int(np.count_nonzero(np.diff(po) == PKT_LEN))
    if n_pkt == 0 and n_std == 0:
        return None
    return "packet" if n_pkt > n_std else "standard"
