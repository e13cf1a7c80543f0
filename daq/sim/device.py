"""A simulated WT9011G4K: WIT bytes for a ``SimWorld`` placement, and its command handling.

The device emits the output ticks due up to ``clock.now_ns()`` in whole numpy blocks. Its
behaviour follows ``docs/witmotion.md``: content per RSW, output rate per RRATE, a baud budget
that silently lowers the delivered rate, writes accepted only within 10 s of an unlock,
settings that survive a reboot only if saved, register reads answered with 0x5F (or 0x71
in the 20-byte packet framing).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from daq.sim.world import DEFAULT_BANDWIDTH_HZ, InjectedFault, SimWorld
from daq.stream import PLACEMENTS
from daq.wit import commands as cmd
from daq.wit.frames import encode_packet61, encode_reply5f, encode_reply71, encode_standard
from daq.wit.units import ANGLE_FULL_SCALE_DEG, GYRO_FULL_SCALE_DPS_DEFAULT, RAW_FULL_SCALE

UNLOCK_WINDOW_S = 10.0  #: writes are accepted this long after an unlock, s
LATENCY_S = 0.001  #: USB-serial adapter latency between a tick and its bytes at the host, s
BITS_PER_BYTE = 10  #: UART 8N1: start + 8 data + stop
VERSION = (0x5A21, 0x0107)  #: simulated firmware version registers 0x2E, 0x2F
RRATE_NOT_IN_TABLE = 0x00  #: RRATE read-back for a rate the documented table has no code for
_RATE_OF_CODE = {code: hz for hz, code in cmd.RRATE_CODES.items()}
_BAUD_OF_CODE = {code: baud for baud, code in cmd.BAUD_CODES.items()}
_BANDWIDTH_OF_CODE = {code: hz for hz, code in cmd.BANDWIDTH_CODES.items()}
#: RSW bit -> standard frame type this simulation can emit (others are accepted, not sent).
_FRAME_OF_BIT = {0: 0x50, 1: 0x51, 2: 0x52, 3: 0x53, 4: 0x54, 9: 0x59}
_BLOCK_TICKS = 65536
LOOKAHEAD_S = 4.0  #: output encoded ahead of time (a change of the world discards it), s
_WALL_START = np.datetime64("2026-01-01T09:00:00", "ms")


@dataclass
class DeviceSettings:
    """The configuration registers that a SAVE writes to flash."""

    rsw: int = 0x0002  #: acceleration only: the study's content at 1.6 kHz
    rate_hz: float = 1600.0  #: configured output rate, Hz (0 = off)
    baud: int = 921600
    #: digital low-pass code (docs/witmotion.md, 0x1F): the factory default, 21 Hz
    bandwidth_code: int = cmd.BANDWIDTH_CODES[round(DEFAULT_BANDWIDTH_HZ)]
    calsw: int = 0


def _rrate_code(rate_hz: float) -> int:
    if rate_hz == 0:
        return cmd.RRATE_OFF
    return cmd.RRATE_CODES.get(float(rate_hz), RRATE_NOT_IN_TABLE)


class SimDevice:
    """WT9011G4K behaviour over one placement of a ``SimWorld``.

    ``poll()`` returns the bytes due since the previous call; ``write(data)`` feeds host
    commands. ``rate_hz`` is the configured output rate (default: the world's sampling rate;
    a rate without a documented RRATE code reads back as 0x00), ``baud`` the device's speed,
    ``rsw`` the content mask, ``framing`` ``"standard"`` (11-byte frames) or ``"packet"``
    (20-byte 0x61), ``battery_v`` what register 0x64 reports (V).
    """

    def __init__(self, world: SimWorld, placement: str, *, rate_hz: float | None = None,
                 baud: int = 921600, rsw: int = 0x0002, framing: str = "standard",
                 battery_v: float = 3.95) -> None:
        if framing not in ("standard", "packet"):
            raise ValueError(f"framing must be 'standard' or 'packet', got {framing!r}")
        if baud not in cmd.BAUD_CODES:
            raise ValueError(f"unsupported baud {baud}; choose one of {sorted(cmd.BAUD_CODES)}")
        self.world = world
        self.clock = world.clock
        self.placement = placement
        self.framing = framing
        self.battery_v = battery_v
        self.settings = DeviceSettings(rsw=rsw, rate_hz=float(
            world.rate_hz if rate_hz is None else rate_hz), baud=baud)
        self.saved = dataclasses.replace(self.settings)
        self.unlocked_until_ns = -1
        rng = np.random.default_rng([world.seed, 7, PLACEMENTS.index(placement)])
        self.device_id_registers = tuple(int(v) for v in rng.integers(0, 0x10000, 6))
        self._rx_tail = b""
        self._pending: list[bytes] = []
        self._pending_len = 0
        # (end offset in the pending bytes, arrival time at the host ns) of each tick's bytes
        self._marks: list[tuple[NDArray[np.int64], NDArray[np.int64]]] = []
        self._fault_start: dict[int, int] = {}  # id(fault) -> first global tick it hits
        self._ahead: tuple[NDArray[np.int64], NDArray[np.int64], bytes] | None = None
        self._ahead_pos = 0
        self._seen_version = world.version
        self._gtick = 0  # ticks emitted or lost since power-on
        self._last_counts = np.zeros(3, dtype=np.int16)
        self._apply_bandwidth()
        self._new_segment(self.clock.now_ns())

    # --- identity and state ----------------------------------------------------------------

    @property
    def device_id(self) -> str:
        """Device id (registers 0x7F-0x84) as 24 hex digits."""
        return "".join(f"{v:04X}" for v in self.device_id_registers)

    @property
    def unlocked(self) -> bool:
        """True while writes are accepted."""
        return self.clock.now_ns() <= self.unlocked_until_ns

    def connected_at(self, t_ns: int) -> bool:
        """False while a ``disconnect`` fault holds at ``t_ns``."""
        return not any(f.t_ns <= t_ns < _fault_end_ns(f)
                       for f in self.world.faults_at(self.placement) if f.kind == "disconnect")

    @property
    def connected(self) -> bool:
        """False while a ``disconnect`` fault holds."""
        return self.connected_at(self.clock.now_ns())

    def bytes_per_tick(self) -> int:
        """Bytes the current content costs per output tick."""
        return 20 if self.framing == "packet" else 11 * len(self._frame_types())

    def delivered_rate_hz(self) -> float:
        """The rate the device really outputs: configured, capped by sampling and baud, Hz."""
        s = self.settings
        bpt = self.bytes_per_tick()
        if s.rate_hz <= 0 or bpt == 0:
            return 0.0
        budget = s.baud / BITS_PER_BYTE / bpt
        # Real parts skip output ticks they cannot send: the rate falls to internal/n.
        n = max(1.0, self.world.rate_hz / s.rate_hz)
        n = max(n, math.ceil(self.world.rate_hz / budget))
        return self.world.rate_hz / n

    @property
    def bandwidth_hz(self) -> float:
        """Bandwidth of the accelerometer's digital low-pass now, Hz."""
        return float(_BANDWIDTH_OF_CODE[self.settings.bandwidth_code])

    def _apply_bandwidth(self) -> None:
        # The filter is physics of the part's output, so the world computes it per placement.
        self.world.set_bandwidth(self.placement, self.bandwidth_hz)

    def _frame_types(self) -> list[int]:
        return [t for bit, t in _FRAME_OF_BIT.items() if self.settings.rsw >> bit & 1]

    def _new_segment(self, t_ns: int) -> None:
        """Restart the output tick grid at ``t_ns`` (after a rate, content or baud change)."""
        self._seg_k0 = self.world.index_at(self.placement, t_ns)
        self._seg_j = 0
        self._discard_ahead()
        rate = self.delivered_rate_hz()
        self._step = self.world.rate_hz / rate if rate > 0 else math.inf

    # --- output -------------------------------------------------------------------------------

    def poll(self) -> bytes:
        """All bytes the device has put on the wire since the previous call."""
        self._generate(self.clock.now_ns())
        return self._take()[0]

    def _take(self) -> tuple[bytes, list[tuple[NDArray[np.int64], NDArray[np.int64]]]]:
        out = b"".join(self._pending)
        marks = self._marks
        self._pending, self._pending_len, self._marks = [], 0, []
        return out, marks

    def poll_reads(self, max_bytes: int) -> list[tuple[int, bytes]]:
        """The bytes of ``poll()`` as host reads of at most ``max_bytes``: (receive time ns,
        bytes).

        Reads end on whole ticks and are stamped when their last tick reached the host: what a
        host reading all along would have seen, however long ago the previous call was (a
        read ending in other bytes, such as a register reply, is stamped now).
        """
        now = self.clock.now_ns()
        self._generate(now)
        data, marks = self._take()
        if not data:
            return []
        if marks:
            ends = np.concatenate([m[0] for m in marks])
            arrive = np.concatenate([m[1] for m in marks])
        else:
            ends = arrive = np.empty(0, dtype=np.int64)
        out: list[tuple[int, bytes]] = []
        start, last_t = 0, 0
        while start < len(data):
            end = len(data)
            if end - start > max_bytes:
                i = int(np.searchsorted(ends, start + max_bytes, side="right")) - 1
                end = int(ends[i]) if i >= 0 and ends[i] > start else start + max_bytes
            i = int(np.searchsorted(ends, end, side="right")) - 1
            t = int(arrive[i]) if i >= 0 and ends[i] == end and ends[i] > start else now
            last_t = max(last_t, min(t, now))
            out.append((last_t, data[start:end]))
            start = end
        return out

    def _generate(self, now_ns: int) -> None:
        """Move the ticks due by ``now_ns`` to the output.

        Ticks are encoded ``LOOKAHEAD_S`` ahead, in one numpy pass, and handed out as they
        fall due: a poll costs a slice, not a pipeline. Any change of the world or of the
        settings discards what was computed ahead (the past is unaffected by a change).
        """
        if self._seen_version != self.world.version:
            self._seen_version = self.world.version
            self._discard_ahead()
        if not math.isfinite(self._step):
            return
        lat = round((LATENCY_S + self.bytes_per_tick() * BITS_PER_BYTE / self.settings.baud)
                    * 1e9)
        limit = now_ns - lat
        while True:
            if self._ahead is None:
                k_avail = self.world.index_at(self.placement, limit) - self._seg_k0
                if k_avail <= 0:
                    return
                j_end = math.ceil(k_avail / self._step)
                lookahead = math.ceil(LOOKAHEAD_S * self.world.rate_hz / self._step)
                n = min(_BLOCK_TICKS, max(j_end - self._seg_j, 0) + lookahead)
                j = np.arange(self._seg_j, self._seg_j + n, dtype=np.int64)
                k = self._seg_k0 + np.floor(j * self._step).astype(np.int64)
                self._ahead = self._encode_block(k, self._gtick)
                self._ahead_pos = 0
            t, offsets, data = self._ahead
            pos = self._ahead_pos
            m = int(np.searchsorted(t[pos:], limit, side="right"))
            if m == 0:
                return
            o0 = int(offsets[pos])
            self._pending.append(data[o0:offsets[pos + m]])
            self._marks.append((self._pending_len + offsets[pos + 1:pos + m + 1] - o0,
                                t[pos:pos + m] + lat))
            self._pending_len += int(offsets[pos + m]) - o0
            self._ahead_pos += m
            self._seg_j += m
            self._gtick += m
            if self._ahead_pos < len(t):
                return
            self._ahead = None

    def _discard_ahead(self) -> None:
        self._ahead = None
        # A drop or corrupt fault first met in discarded ticks is met again when they are redone.
        self._fault_start = {f: g for f, g in self._fault_start.items() if g < self._gtick}

    def _encode_block(self, k: NDArray[np.int64],
                      g0: int) -> tuple[NDArray[np.int64], NDArray[np.int64], bytes]:
        """Encode ticks at world samples ``k``: (tick times ns, byte offset per tick, bytes)."""
        w, p = self.world, self.placement
        t_all = w.sample_times_ns(p, k)
        keep, corrupt = self._fault_masks(t_all, g0)
        offsets = np.zeros(len(k) + 1, dtype=np.int64)
        np.cumsum(keep * self.bytes_per_tick(), out=offsets[1:])
        return t_all, offsets, self._encode(k[keep], t_all[keep], corrupt[keep])

    def _encode(self, k: NDArray[np.int64], t: NDArray[np.int64],
                corrupt: NDArray[np.bool_]) -> bytes:
        if len(k) == 0:
            return b""
        w, p = self.world, self.placement
        n = len(k)
        acc = w.acc_counts(p, k)
        self._last_counts = acc[-1].copy()
        types = self._frame_types()
        need_gyro = self.framing == "packet" or 0x52 in types
        gyro = _raw(w.gyro_dps(p, k), GYRO_FULL_SCALE_DPS_DEFAULT) if need_gyro else acc
        ang = np.array([_raw_scalar(a, ANGLE_FULL_SCALE_DEG) for a in w.angles_deg(p)],
                       dtype=np.int16)
        if self.framing == "packet":
            raw9 = np.empty((n, 9), dtype=np.int16)
            raw9[:, 0:3], raw9[:, 3:6], raw9[:, 6:9] = acc, gyro, ang
            frames = np.frombuffer(encode_packet61(raw9), dtype=np.uint8).reshape(n, 20)
            frames = frames.copy()
            frames[corrupt, 1] ^= 0x20  # a damaged type byte: the decoder must resync
            return frames.tobytes()
        temp = np.int16(round(w.temperature_c(p) * 100))
        parts = []
        for ftype in types:
            raw4 = np.zeros((n, 4), dtype=np.int16)
            if ftype == 0x50:
                raw4 = _time_raw(t - w.start_ns)
            elif ftype == 0x51:
                raw4[:, :3], raw4[:, 3] = acc, temp
            elif ftype == 0x52:
                raw4[:, :3], raw4[:, 3] = gyro, temp
            elif ftype == 0x53:
                raw4[:, :3], raw4[:, 3] = ang, VERSION[1]
            elif ftype == 0x54:
                raw4[:, :3] = np.rint(w.rotation[p].T @ np.array([200.0, 0.0, -450.0]))
            elif ftype == 0x59:
                raw4[:] = _quaternion_raw(w.rotation[p])
            parts.append(np.frombuffer(encode_standard(ftype, raw4),
                                       dtype=np.uint8).reshape(n, 11))
        if not parts:
            return b""
        out = np.stack(parts, axis=1)  # (tick, frame type, 11): frames of one tick together
        if corrupt.any():
            out = out.copy()
            out[corrupt, 0, 2] ^= 0xA5  # one data byte: the checksum no longer matches
        return out.tobytes()

    def _fault_masks(self, t: NDArray[np.int64],
                     g0: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        keep = np.ones(len(t), dtype=bool)
        corrupt = np.zeros(len(t), dtype=bool)
        g = g0 + np.arange(len(t))
        for f in self.world.faults_at(self.placement):
            if f.kind in ("stall", "disconnect"):
                keep &= ~((t >= f.t_ns) & (t < _fault_end_ns(f)))
                continue
            start = self._fault_start.get(id(f))
            if start is None:
                hit = np.nonzero(t >= f.t_ns)[0]
                if len(hit) == 0:
                    continue
                start = self._fault_start[id(f)] = int(g[hit[0]])
            frames = int(f.params.get("frames", 16 if f.kind == "drop" else 5))
            sel = (g >= start) & (g < start + frames)
            if f.kind == "drop":
                keep &= ~sel
            else:
                corrupt |= sel
        return keep, corrupt

    # --- commands -----------------------------------------------------------------------------

    def write(self, data: bytes) -> None:
        """Host -> device bytes; complete commands take effect now, replies are queued."""
        now = self.clock.now_ns()
        if not self.connected_at(now):
            return
        self._generate(now)  # what was on the wire before the command goes out first
        commands, self._rx_tail = cmd.parse_commands(self._rx_tail + data)
        for c in commands:
            self._handle(c.reg, c.value, now)

    def _handle(self, reg: int, value: int, now: int) -> None:
        if reg == cmd.REG_UNLOCK:
            if value == cmd.UNLOCK_VALUE:
                self.unlocked_until_ns = now + round(UNLOCK_WINDOW_S * 1e9)
            return
        if reg == cmd.REG_READ:
            reply = self._reply(value & 0xFF)
            self._pending.append(reply)
            self._pending_len += len(reply)
            return
        if now > self.unlocked_until_ns:
            return  # a locked part ignores writes without a word, as the real one does
        s = self.settings
        if reg == cmd.REG_SAVE:
            if value == 0x0000:
                self.saved = dataclasses.replace(s)
            elif value == 0x00FF:
                self.settings = dataclasses.replace(self.saved)
                self.unlocked_until_ns = -1
                self._apply_bandwidth()
                self._new_segment(now)
            elif value == 0x0001:
                self.settings = DeviceSettings(rate_hz=self.world.rate_hz)
                self._apply_bandwidth()
                self._new_segment(now)
            return
        if reg == cmd.REG_RSW:
            s.rsw = value & 0x07FF
        elif reg == cmd.REG_RRATE:
            if value == cmd.RRATE_OFF:
                s.rate_hz = 0.0
            elif value in _RATE_OF_CODE:
                s.rate_hz = _RATE_OF_CODE[value]
            else:
                return
        elif reg == cmd.REG_BAUD:
            if value not in _BAUD_OF_CODE:
                return
            s.baud = _BAUD_OF_CODE[value]
        elif reg == cmd.REG_BANDWIDTH:
            if value in _BANDWIDTH_OF_CODE:
                s.bandwidth_code = value
                self._apply_bandwidth()  # bumps the world's version: output ahead is redone
            return
        elif reg == cmd.REG_CALSW:
            s.calsw = value
            return
        else:
            return
        self._new_segment(now)

    def register(self, reg: int) -> int:
        """Value (uint16) of register ``reg`` as a read returns it."""
        s = self.settings
        if reg == cmd.REG_CALSW:
            return s.calsw
        if reg == cmd.REG_RSW:
            return s.rsw
        if reg == cmd.REG_RRATE:
            return _rrate_code(s.rate_hz)
        if reg == cmd.REG_BAUD:
            return cmd.BAUD_CODES[s.baud]
        if reg == cmd.REG_BANDWIDTH:
            return s.bandwidth_code
        if reg in (cmd.REG_GYRORANGE, cmd.REG_ACCRANGE):
            return 3  # 2000 deg/s, 16 g on the JY901 family
        if reg in (cmd.REG_VERSION, cmd.REG_VERSION + 1):
            return VERSION[reg - cmd.REG_VERSION]
        if 0x34 <= reg <= 0x36:
            return int(self._last_counts[reg - 0x34]) & 0xFFFF
        if reg == cmd.REG_BATTERY:
            return round(self.battery_v * 100)
        if cmd.REG_DEVICE_ID <= reg < cmd.REG_DEVICE_ID + 6:
            return self.device_id_registers[reg - cmd.REG_DEVICE_ID]
        return 0

    def _reply(self, first: int) -> bytes:
        if self.framing == "packet":
            return encode_reply71(first, [self.register(first + i) for i in range(8)])
        return encode_reply5f(first, [self.register(first + i) for i in range(4)])


def garbage(data_len: int, host_baud: int, device_baud: int, seed: int) -> bytes:
    """What a UART at ``host_baud`` makes of ``data_len`` bytes sent at ``device_baud``."""
    n = int(data_len * min(1.0, host_baud / device_baud)) if data_len else 0
    return np.random.default_rng([seed, data_len]).integers(0, 256, n, dtype=np.uint8).tobytes()


def _fault_end_ns(f: InjectedFault) -> float:
    """End of a stall (2 s by default) or disconnect (for good by default), ns."""
    dur = f.params.get("duration_s", 2.0 if f.kind == "stall" else None)
    return math.inf if dur is None else f.t_ns + float(dur) * 1e9


def _raw(x: NDArray[np.float64], full_scale: float) -> NDArray[np.int16]:
    return np.clip(np.rint(x / full_scale * RAW_FULL_SCALE), -32768, 32767).astype(np.int16)


def _raw_scalar(x: float, full_scale: float) -> int:
    return max(-32768, min(32767, round(x / full_scale * RAW_FULL_SCALE)))


def _quaternion_raw(r: NDArray[np.float64]) -> NDArray[np.int16]:
    w = math.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    if w > 1e-6:
        q = np.array([w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w),
                      (r[1, 0] - r[0, 1]) / (4 * w)])
    else:  # a half-turn: any axis form will do for a simulated reading
        q = np.array([0.0, 1.0, 0.0, 0.0])
    return _raw(q, 1.0)


def _time_raw(dt_ns: NDArray[np.int64]) -> NDArray[np.int16]:
    """0x50 payloads (YY MM DD hh mm ss msL msH) as four int16 words, from device time."""
    ts = _WALL_START + (dt_ns // 1_000_000).astype("timedelta64[ms]")
    years = ts.astype("datetime64[Y]")
    months = ts.astype("datetime64[M]")
    days = ts.astype("datetime64[D]")
    ms_of_day = (ts - days).astype(np.int64)
    b = np.empty((len(dt_ns), 8), dtype=np.uint8)
    b[:, 0] = years.astype(np.int64) + 1970 - 2000
    b[:, 1] = (months - years).astype(np.int64) + 1
    b[:, 2] = (days - months).astype(np.int64) + 1
    b[:, 3] = ms_of_day // 3_600_000
    b[:, 4] = ms_of_day // 60_000 % 60
    b[:, 5] = ms_of_day // 1000 % 60
    ms = ms_of_day % 1000
    b[:, 6], b[:, 7] = ms & 0xFF, ms >> 8
    return b.view("<i2").reshape(len(dt_ns), 4).astype(np.int16)
