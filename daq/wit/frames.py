"""WIT frames of the WT9011G4K: the frame types, the frame table, and the encoders.

Two framings share the ``0x55`` header byte (see ``docs/witmotion.md``):

- 11-byte standard frames ``55 TYPE d0..d7 SUM`` (UART), TYPE 0x50-0x5A and 0x5F;
- 20-byte packets ``55 61`` + nine int16 and register replies ``55 71 regL regH`` + eight
  registers (BLE / USB-C). These carry no checksum, so only range checks guard them.

Finding frames in a byte stream is ``daq.wit.scan``; decoding a stream, ``daq.wit.decoder``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from daq.wit import units

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa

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

#: Every 11-byte TYPE the vendor's C parser accepts with a valid SUM: 0x50-0x5A and the reply
#: 0x5F are decoded; 0x5B-0x5E (no vendor source names them) are kept as frames of their TYPE,
#: without columns, so that they are not counted as skipped bytes (docs/witmotion.md).
STANDARD_TYPES: tuple[int, ...] = tuple(range(0x50, 0x60))
PACKET_TYPES: tuple[int, ...] = (TYPE_PACKET, TYPE_REPLY_BLE)

FRAME_LEN = np.zeros(256, dtype=np.int64)
FRAME_LEN[list(STANDARD_TYPES)] = STD_LEN
FRAME_LEN[list(PACKET_TYPES)] = PKT_LEN

N_WORDS = 9  # int16 words after the two header bytes of a 20-byte packet
PITCH_LIMIT_RAW = int(units.PITCH_LIMIT_DEG / units.ANGLE_FULL_SCALE_DEG * units.RAW_FULL_SCALE)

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
    # SUM: the low byte of the sum of the ten bytes before it, i.e. a sum that wraps in uint8
    # (column adds: a reduction along rows of ten bytes is many times slower).
    total = np.full(n, (HEADER + type_code) & 0xFF, dtype=np.uint8)
    for c in range(2, 10):
        total += out[:, c]
    out[:, 10] = total
    return out.tobytes()


def encode_packet61(raw: ArrayLike) -> bytes:
    """Encode 20-byte ``55 61`` packets from raw int16, shape (N, 9).

    Word order: ax ay az wx wy wz roll pitch yaw.
    """
    words = np.asarray(raw, dtype=np.int64).reshape(-1, N_WORDS).astype(np.int16)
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
    # 0x5B-0x5E: valid frames of a TYPE no vendor source names; counted, no columns
    **{t: () for t in range(0x5B, 0x5F)},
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

    def __getitem__(self, rows: slice) -> Frames:
        """The frames of a range of rows."""
        return Frames(self.offset[rows], self.type[rows], self.words[rows],
                      self.gyro_full_scale_dps)

    def types_present(self) -> list[int]:
        """The TYPE bytes that occur, in ascending order."""
        return np.flatnonzero(np.bincount(self.type, minlength=256)).tolist()

    def _columns(self, present: list[int]
                 ) -> dict[str, tuple[NDArray[np.float64], NDArray[np.bool_]]]:
        """Each physical column of the frame types ``present``: its values, and which rows
        hold one (those of its types). No gather and no scatter: each type's formulas run
        over every row (the words are column-major, so that is a few contiguous passes);
        what a row of another type holds is never read. Columns of one type share one
        validity array."""
        cols: dict[str, tuple[NDArray[np.float64], NDArray[np.bool_]]] = {}
        for t in present:
            of_t = self.type == t
            used = N_WORDS if t in PACKET_TYPES else 4
            for name, v in _physical(t, self.words[:, :used], self.gyro_full_scale_dps).items():
                if name in cols:  # a column two types share (temp_c, the 0x61 packet's)
                    was, valid = cols[name]
                    cols[name] = (np.where(of_t, v, was), valid | of_t)
                else:
                    cols[name] = (v, of_t)
        return {c: cols[c] for c in value_columns(present)}

    def values(self) -> dict[str, NDArray[np.float64]]:
        """Physical values by column (NaN where a frame's type has no such value)."""
        return {name: np.where(valid, v, np.nan)
                for name, (v, valid) in self._columns(self.types_present()).items()}

    def to_arrow(self, types: list[int] | None = None) -> pa.Table:
        """The ``daq decode`` table as Arrow: offset, type (dictionary-encoded "0x51", ...),
        then the physical columns, null where a frame's type has no such value.

        ``types``: the frame types whose columns the table has (default: those present), so
        that tables of consecutive parts of one capture share a schema. Built with array
        operations only (``_columns``); a column's validity bitmap says which rows are of
        its types.
        """
        import pyarrow as pa

        present = self.types_present() if types is None else sorted(types)
        n = len(self)
        lookup = np.zeros(256, dtype=np.int8)
        lookup[present] = np.arange(len(present), dtype=np.int8)
        texts = [f"0x{t:02X}".encode() for t in present]
        ends = np.cumsum([0, *map(len, texts)], dtype=np.int32)
        arrays: dict[str, pa.Array] = {
            "offset": _over(self.offset.astype(np.int64, copy=False), pa.int64()),
            "type": pa.DictionaryArray.from_arrays(
                _over(lookup[self.type], pa.int8()),
                pa.Array.from_buffers(pa.string(), len(texts),
                                      [None, pa.py_buffer(ends), pa.py_buffer(b"".join(texts))])),
        }
        bitmaps: dict[int, tuple[pa.Buffer, int]] = {}  # columns of one type share theirs
        for name, (values, valid) in self._columns(present).items():
            if id(valid) not in bitmaps:
                bitmaps[id(valid)] = (pa.py_buffer(np.packbits(valid, bitorder="little")),
                                      n - int(np.count_nonzero(valid)))
            bitmap, nulls = bitmaps[id(valid)]
            arrays[name] = _over(values.astype(np.float64, copy=False), pa.float64(), bitmap,
                                 nulls)
        return pa.table(arrays)

    def to_pandas(self) -> pd.DataFrame:
        """The ``daq decode`` table: offset, type as "0x51", then physical columns."""
        import pandas as pd

        texts = np.array([f"0x{t:02X}" for t in range(256)], dtype=object)
        table: dict[str, object] = {"offset": self.offset, "type": texts[self.type]}
        table.update(self.values())
        return pd.DataFrame(table)


def _over(values: NDArray[Any], kind: pa.DataType, validity: pa.Buffer | None = None,
          nulls: int = 0) -> pa.Array:
    """An Arrow array over a numpy array's memory, with an optional validity bitmap.

    Built from buffers: ``pa.array`` of a numpy array (or of a list) imports pandas, 0.4 s
    of a ``daq decode`` that has no use for it.
    """
    import pyarrow as pa

    data = np.ascontiguousarray(values)
    return pa.Array.from_buffers(kind, len(data), [validity, pa.py_buffer(data)], nulls)


def value_columns(types: list[int]) -> list[str]:
    """The physical columns of a table of frames of ``types``, in table order."""
    return [c for c in _COLUMN_ORDER if any(c in TYPE_COLUMNS.get(t, ()) for t in types)]


def _physical(
    t: int, words: NDArray[np.int16], gyro_fs_dps: float
) -> dict[str, NDArray[np.float64]]:
    """Physical columns of frames of type ``t`` from their payload words."""
    w = words.astype(np.float64)  # signed words
    u = words.view(np.uint16).astype(np.float64) if t in _UNSIGNED_TYPES else w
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


#: The frame types whose columns read words as unsigned.
_UNSIGNED_TYPES = frozenset((TYPE_ANGLE, TYPE_PORT, TYPE_PRESSURE, TYPE_LONLAT, TYPE_GPS,
                             TYPE_TIME, TYPE_REPLY, TYPE_REPLY_BLE))


def _empty_frames(gyro_fs_dps: float) -> Frames:
    return Frames(
        np.zeros(0, np.int64), np.zeros(0, np.uint8), np.zeros((0, N_WORDS), np.int16), gyro_fs_dps
    )

