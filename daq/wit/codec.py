"""WIT codec of the WT9011G4K: a streaming, vectorised decoder and the frame encoders.

Two framings share the ``0x55`` header byte (see ``shared/docs/witmotion.md``):

- 11-byte standard frames ``55 TYPE d0..d7 SUM`` (UART), TYPE 0x50-0x5A and 0x5F;
- 20-byte packets ``55 61`` + nine int16 and register replies ``55 71 regL regH`` + eight
  registers (BLE / USB-C). These carry no checksum, so only range checks guard them.

Resync follows the rule of ``witmotion.md``: a candidate is a 0x55 followed by a known TYPE;
a valid candidate claims its bytes, an invalid one costs ONE byte. Where valid candidates
overlap (only in corrupted data) the one whose end lands on the start of another valid
frame ("anchored") wins, then a checksummed frame wins over an unchecked packet, then the
earlier one. That keeps an intact frame from being swallowed by lookalike garbage in front
of it. Every decision looks only forward, so any split of a stream into reads decodes to
the same frames; decisions that need bytes not yet received are carried to the next feed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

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
    words: NDArray[np.int16]  #: (N, 9) int16 payload words (standard frames use the first 4)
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
        sc = _scan(buf, final, self._prev_std)
        if sc.starts.size:
            self._prev_std = bool(buf[sc.starts[-1] + 1] in STANDARD_TYPES)
        starts, words, cut = sc.starts, sc.words, sc.cut
        self.stats.checksum_errors += sc.checksum_errors
        types = buf[starts + 1]
        frames = Frames(starts + self._base, types, words, self.gyro_full_scale_dps)
        lens = _FRAME_LEN[types]
        self.stats.bytes_skipped += int(cut - int(lens.sum()))
        if types.size:
            counts = np.bincount(types, minlength=256)
            for t in np.flatnonzero(counts).tolist():
                self.stats.frames_by_type[t] = self.stats.frames_by_type.get(t, 0) + int(counts[t])
        self._carry = buf[cut:].copy()
        self._base += cut
        return Decoded(frames, self._samples(types, words), self._replies(frames))

    def _samples(
        self, types: NDArray[np.uint8], w: NDArray[np.int16]
    ) -> dict[str, NDArray[np.float32]]:
        is_pkt = types == TYPE_PACKET
        is_acc = types == TYPE_ACC
        rows = np.flatnonzero(is_acc | is_pkt)
        a = np.float32(units.ACC_FULL_SCALE_G / units.RAW_FULL_SCALE)
        acc = w[rows, :3].astype(np.float32) * a
        out: dict[str, NDArray[np.float32]] = {
            "ax": acc[:, 0].copy(), "ay": acc[:, 1].copy(), "az": acc[:, 2].copy()
        }
        g = self.gyro_full_scale_dps / units.RAW_FULL_SCALE
        d = units.ANGLE_FULL_SCALE_DEG / units.RAW_FULL_SCALE
        fills = (
            ("gyro", ("wx", "wy", "wz"), TYPE_GYRO, 3, g),
            ("angle", ("roll", "pitch", "yaw"), TYPE_ANGLE, 6, d),
            ("temp", ("temp_c",), TYPE_ACC, -1, units.TEMP_LSB_C),
        )
        for key, names, own_type, pkt_col, scale in fills:
            own = types == own_type
            src = np.flatnonzero(own | is_pkt) if pkt_col >= 0 else np.flatnonzero(own)
            if src.size:
                self._seen.add(key)
            if key not in self._seen:
                continue
            if pkt_col >= 0:
                raw = np.where(own[src, None], w[src, 0:3], w[src, pkt_col : pkt_col + 3])
            else:
                raw = w[src, 3:4]
            vals = np.vstack((self._last[key][None, : len(names)], raw * scale))
            # Row k of vals (k >= 1) is source frame k-1; row 0 is the state of earlier feeds.
            rank = np.zeros(types.shape[0], dtype=np.int64)
            rank[src] = np.arange(1, src.shape[0] + 1)
            latest = np.maximum.accumulate(rank)[rows] if rows.size else rows
            filled = vals[latest].astype(np.float32)
            self._last[key] = vals[-1].copy()
            for k, name in enumerate(names):
                out[name] = np.ascontiguousarray(filled[:, k])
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


def _rank_of(mask: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Position of each True element among the True elements (undefined elsewhere)."""
    rank = np.empty(mask.shape[0], dtype=np.int64)
    rank[mask] = np.arange(int(np.count_nonzero(mask)))
    return rank


@dataclass
class _Scan:
    starts: NDArray[np.int64]  #: sorted starts of the accepted frames
    words: NDArray[np.int16]  #: (N, 9) payload words of the accepted frames
    cut: int  #: bytes from here on are undecided and go to the next feed
    checksum_errors: int  #: failed standard candidates before ``cut`` outside any frame


def _rows(buf: NDArray[np.uint8], starts: NDArray[np.int64], length: int) -> NDArray[np.uint8]:
    """The ``length`` bytes at each of ``starts``, shape (N, length)."""
    n = buf.shape[0]
    if n < length or starts.size == 0:
        return np.zeros((0, length), dtype=np.uint8)
    # One overlapping record per byte offset: gathering records is a plain memcpy per row,
    # several times faster than 2-D fancy indexing of a sliding window.
    buf = np.ascontiguousarray(buf)
    records = np.ndarray(shape=(n - length + 1,), dtype=f"V{length}", buffer=buf, strides=(1,))
    rows: NDArray[np.uint8] = records[starts].view(np.uint8).reshape(-1, length)
    return rows


def _scan(buf: NDArray[np.uint8], final: bool, prev_std: bool | None) -> _Scan:
    """Find and validate candidate frames in ``buf`` and pick the frames (see module doc)."""
    n = int(buf.shape[0])
    hdr = np.flatnonzero(buf[:-1] == HEADER)
    flen = _FRAME_LEN[buf[hdr + 1]]
    known = flen > 0
    hdr, flen = hdr[known], flen[known]
    complete = hdr + flen <= n
    cut = n
    if not final and n:
        if buf[n - 1] == HEADER:
            cut = n - 1  # the TYPE byte has not arrived yet
        if not complete.all():
            cut = min(cut, int(hdr[~complete][0]))
    cand, clen = hdr[complete], flen[complete]

    valid = np.zeros(cand.shape[0], dtype=bool)
    std = clen == STD_LEN
    s = cand[std]
    rs = _rows(buf, s, STD_LEN)
    total = rs[:, 0].copy()
    for k in range(1, 10):
        total += rs[:, k]  # uint8 wraps: the sum mod 256, exactly what SUM is
    sum_ok = total == rs[:, 10]
    valid[std] = sum_ok
    pkt = ~std
    p = cand[pkt]
    rp = _rows(buf, p, PKT_LEN)
    wp = np.ascontiguousarray(rp[:, 2:]).view("<i2")
    if p.size:
        # Acceleration and roll/yaw fill the whole int16 range, so the checks left are
        # |pitch| <= 90 deg for 0x61 and a register address below 0x100 for 0x71.
        is61 = rp[:, 1] == TYPE_PACKET
        pitch_ok = np.abs(wp[:, 7].astype(np.int32)) <= _PITCH_LIMIT_RAW
        valid[pkt] = np.where(is61, pitch_ok, rp[:, 3] == 0)

    vi = np.flatnonzero(valid)
    vs, es = cand[vi], cand[vi] + clen[vi]
    accepted = np.zeros(vs.shape[0], dtype=bool)
    if vs.size:
        runmax = np.maximum.accumulate(es)
        new_cluster = np.concatenate(([True], vs[1:] >= runmax[:-1]))
        multi = np.zeros(vs.shape[0], dtype=bool)
        overlap = np.flatnonzero(~new_cluster)
        multi[overlap] = True
        multi[overlap - 1] = True
        if not final:
            while True:
                # An overlap with undecided bytes, or an anchor not yet known, must wait.
                bad = (vs < cut) & ((es > cut) | (multi & (es >= cut)))
                if not bad.any():
                    break
                first = int(np.flatnonzero(bad)[0])
                cut = int(vs[np.flatnonzero(new_cluster[: first + 1])[-1]])
        live = vs < cut
        accepted = live & ~multi
        todo = live & multi
        if todo.any():
            _resolve_clusters(vs, es, std[vi], new_cluster, todo, n, final, prev_std, accepted)
    acc = vi[accepted]
    starts = cand[acc]
    # 12 words per row so that a standard payload is one aligned uint64 store.
    wbuf = np.zeros((acc.shape[0], 12), dtype=np.int16)
    acc_std = std[acc]
    n_std = int(np.count_nonzero(acc_std))
    if n_std:
        payload = np.ascontiguousarray(rs[:, 2:10]).view(np.uint64)[:, 0]
        rank = _rank_of(std)[acc[acc_std]]
        dst = wbuf.view(np.uint64)[:, 0]
        if n_std == acc.shape[0]:
            dst[:] = payload[rank]
        else:
            dst[acc_std] = payload[rank]
    if n_std < acc.shape[0]:
        rank = _rank_of(pkt)[acc[~acc_std]]
        if n_std == 0:
            wbuf[:, :_N_WORDS] = wp[rank]
        else:
            wbuf[np.flatnonzero(~acc_std), :_N_WORDS] = wp[rank]
    words = wbuf[:, :_N_WORDS]

    bad_pos = s[~sum_ok]
    bad_pos = bad_pos[bad_pos < cut]
    if bad_pos.size and starts.size:
        k = np.searchsorted(starts, bad_pos, side="right") - 1
        covered = (k >= 0) & (bad_pos < es[accepted][np.maximum(k, 0)])
        bad_pos = bad_pos[~covered]
    return _Scan(starts.astype(np.int64), words, cut, int(bad_pos.size))


def _resolve_clusters(
    vs: NDArray[np.int64],
    es: NDArray[np.int64],
    checked: NDArray[np.bool_],
    new_cluster: NDArray[np.bool_],
    todo: NDArray[np.bool_],
    n: int,
    final: bool,
    prev_std: bool | None,
    accepted: NDArray[np.bool_],
) -> None:
    """Pick frames among overlapping valid candidates (rare: corrupted data only).

    Preference, strongest first: the framing of the last accepted frame (a device sends
    one framing), anchored (ends where another valid frame starts), checksummed, earlier.
    """
    idx_all = np.flatnonzero(todo)
    e = es[idx_all]
    k = np.minimum(np.searchsorted(vs, e), vs.shape[0] - 1)
    anchored = ((vs[k] == e) | (final & (e == n))).tolist()
    chk = dict(zip(idx_all.tolist(), checked[idx_all].tolist(), strict=True))
    singles = np.flatnonzero(accepted)
    last_cluster_pick = -1
    cluster_of = np.searchsorted(np.flatnonzero(new_cluster), idx_all, side="right")
    for c in np.unique(cluster_of).tolist():
        sel = np.flatnonzero(cluster_of == c)
        idx = idx_all[sel].tolist()
        j0 = int(np.searchsorted(singles, idx[0])) - 1
        before = max(int(singles[j0]) if j0 >= 0 else -1, last_cluster_pick)
        framing = bool(checked[before]) if before >= 0 else prev_std
        score = {
            i: 4 * (chk[i] == framing) + 2 * anchored[m] + chk[i]
            for i, m in zip(idx, sel.tolist(), strict=True)
        }
        claimed = -1
        for j, i in enumerate(idx):
            if vs[i] < claimed:
                continue
            rivals = [q for q in idx[j + 1 :] if vs[q] < es[i]]
            if any(score[q] > score[i] for q in rivals):
                continue  # advance: a better frame starts inside this one
            accepted[i] = True
            claimed = int(es[i])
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
