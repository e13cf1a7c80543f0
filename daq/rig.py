"""Sensors and the four-sensor rig.

A ``Sensor`` turns the reads of one transport into stream items: every read as a ``RawChunk``
(the truth, kept for re-decoding) and the decoded samples as ``SampleBatch``es of 10-100 ms
whose times come from the sensor's ``SampleTimeModel``. It also watches its own health and says,
in an operator's words, what is wrong: a rate below the configured one, rising checksum
failures, silence (with a guess at why), a disconnect.

A rig file (TOML) names the transport of each placement::

    rate_hz = 1600                      # expected rate of every sensor (default 1600)

    [sensors.forehead]
    url = "serial:///dev/serial/by-id/usb-WCH_USB_Serial-if00?baud=921600"
    device_id = "1A2B3C4D5E6F708192A3B4C5"   # optional: registers 0x7F-0x84, 24 hex digits
    # rate_hz = 1600                    # optional per sensor

and likewise ``[sensors.backhead]``, ``[sensors.seat]``, ``[sensors.plate]``.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import tomllib
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from daq.clock import Clock
from daq.sample_times import SampleTimeModel
from daq.stream import PLACEMENTS, Health, RawChunk, SampleBatch, StreamItem
from daq.transports import SCHEMES, Transport, TransportError, open_transport
from daq.wit import commands as cmd
from daq.wit.decoder import Decoder, RegisterReply

if TYPE_CHECKING:
    from daq.sim import SimWorld

DEFAULT_RATE_HZ = 1600.0
SILENT_S = 2.0  #: no bytes (or no valid frames) for this long means a silent sensor, s
RECONNECT_EVERY_S = 2.0  #: how often a lost sensor is retried, s
RATE_TOLERANCE = 0.95  #: delivered below this fraction of the configured rate is a warning
DEVICE_ID_REGISTERS = 6  #: 0x7F..0x84


class RigError(Exception):
    """A rig file or spec is wrong, or a sensor of it cannot be opened; the message says which
    key and why."""


@dataclass(frozen=True)
class ConfigCheck:
    """One register written by ``Sensor.configure`` and what the device reads back."""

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


def gravity_direction(ax: float, ay: float, az: float) -> str:
    """The sensor axis gravity lies along, and how far off it, e.g. ``-z (4° off)``."""
    v = np.array([ax, ay, az], dtype=np.float64)
    norm = float(np.linalg.norm(v))
    if not np.isfinite(norm) or norm < 0.2:
        return "?"
    u = v / norm
    i = int(np.argmax(np.abs(u)))
    sign = "+" if u[i] > 0 else "-"
    off = math.degrees(math.acos(min(1.0, abs(float(u[i])))))
    return f"{sign}{'xyz'[i]} ({off:.0f}° off)"


class Sensor:
    """One sensor of the rig: its transport, decoder, sample-time model and health.

    ``configured_hz`` is the rate the sensor should deliver; ``device_id`` (24 hex digits)
    is checked by ``check_device_id``. ``clock`` defaults to the transport's clock.
    """

    def __init__(
        self,
        placement: str,
        transport: Transport,
        configured_hz: float,
        device_id: str | None = None,
        *,
        clock: Clock | None = None,
        gyro_full_scale_dps: float = 2000.0,
        auto_reconnect: bool = True,
    ) -> None:
        self.placement = placement
        self.transport = transport
        self.configured_hz = float(configured_hz)
        self.device_id = device_id
        self.clock: Clock = clock if clock is not None else transport.clock
        self.decoder = Decoder(gyro_full_scale_dps)
        self.sample_times = SampleTimeModel(self.configured_hz)
        self.auto_reconnect = auto_reconnect
        self._min_batch = max(1, math.ceil(0.010 * self.configured_hz))
        self._max_batch = max(1, math.floor(0.100 * self.configured_hz))
        self._pending_t: list[NDArray[np.int64]] = []
        self._pending_cols: list[dict[str, NDArray[np.float32]]] = []
        self._next_index = 0
        self._held: list[StreamItem] = []
        self._stream_bytes = 0  # bytes fed to the decoder so far
        self._replies: list[RegisterReply] = []
        self._opened_ns = self.clock.now_ns()
        self._last_bytes_ns: int | None = None
        self._last_frame_ns: int | None = None
        self._last_reconnect_ns = self._opened_ns
        self._reported = (0, 0)  # checksum errors, drops at the last health()
        self._was_connected = True
        #: latest value of every column, physical units (for the live display)
        self.last_values: dict[str, float] = {}

    # --- streaming ---------------------------------------------------------------------------

    def poll(self, timeout_s: float = 0.0) -> list[StreamItem]:
        """Read what arrived: a ``RawChunk`` per read, ``SampleBatch``es of 10-100 ms."""
        items, self._held = self._held, []
        connected = self.transport.connected
        if not connected:
            if self._was_connected:
                items += self.flush()
            self._was_connected = False
            if self.auto_reconnect:
                now = self.clock.now_ns()
                if now - self._last_reconnect_ns >= RECONNECT_EVERY_S * 1e9:
                    self._last_reconnect_ns = now
                    # still gone: health() keeps saying so, and it is retried later
                    with contextlib.suppress(TransportError):
                        self.reconnect()
            return items
        self._was_connected = True
        try:
            reads = self.transport.read(timeout_s)
        except TransportError:
            return items + self.flush()
        if not reads:
            return items + self._batches(final=False)
        for t, data in reads:
            items.append(RawChunk(self.placement, t, data))
        # one decoder call per poll, not per read: the codec's cost is mostly per call
        sizes = np.fromiter((len(d) for _, d in reads), dtype=np.int64, count=len(reads))
        ends = self._stream_bytes + np.cumsum(sizes)
        self._stream_bytes = int(ends[-1])
        dec = self.decoder.feed(b"".join(d for _, d in reads))
        self._replies.extend(dec.replies)
        self._last_bytes_ns = reads[-1][0]
        if len(dec.frames):
            self._last_frame_ns = reads[-1][0]
        if dec.n_samples:
            # each sample is due at the read that completed its frame
            f = dec.frames
            is_acc = (f.type == 0x51) | (f.type == 0x61)
            frame_end = f.offset[is_acc] + np.where(f.type[is_acc] == 0x61, 20, 11)
            which = np.searchsorted(ends, frame_end, side="left")
            n_per_read = np.bincount(which, minlength=len(reads))
            t_reads = np.fromiter((t for t, _ in reads), dtype=np.int64, count=len(reads))
            self._pending_t.append(self.sample_times.update(t_reads, n_per_read))
            self._pending_cols.append(dec.samples)
        items += self._batches(final=False)
        return items

    def flush(self) -> list[StreamItem]:
        """Emit the samples still held back (at a disconnect or the end of a run)."""
        return list(self._batches(final=True))

    def _batches(self, *, final: bool) -> list[SampleBatch]:
        if not self._pending_t:
            return []
        t = np.concatenate(self._pending_t)
        if t.size < self._min_batch and not final:
            return []
        names = sorted({k for c in self._pending_cols for k in c})
        cols: dict[str, NDArray[np.float32]] = {}
        for name in names:
            parts = [
                c[name] if name in c else np.full(len(c["ax"]), np.nan, np.float32)
                for c in self._pending_cols
            ]
            cols[name] = np.concatenate(parts).astype(np.float32, copy=False)
        self._pending_t, self._pending_cols = [], []
        for name, v in cols.items():
            self.last_values[name] = float(v[-1])
        # equal pieces of at most 100 ms, each at least 10 ms when the whole is
        pieces = max(1, math.ceil(t.size / self._max_batch))
        bounds = (np.arange(pieces + 1) * t.size // pieces).tolist()
        out: list[SampleBatch] = []
        # views of arrays made here and never written again: nothing to copy
        for lo, hi in itertools.pairwise(bounds):
            out.append(
                SampleBatch(
                    self.placement,
                    self._next_index,
                    t[lo:hi],
                    {k: v[lo:hi] for k, v in cols.items()},
                )
            )
            self._next_index += hi - lo
        # averaged only when asked for (a display's rate, not the poll's)
        self._gravity_tail = {a: out[-1].columns[a][-50:] for a in ("ax", "ay", "az")
                              if a in out[-1].columns}
        return out

    @property
    def gravity(self) -> str:
        """Where gravity points in the sensor frame, from the latest samples."""
        tail = getattr(self, "_gravity_tail", None)
        if not tail or len(tail) < 3:
            return "?"
        with warnings.catch_warnings():  # an all-NaN tail (no acceleration frames) is a "?"
            warnings.simplefilter("ignore", RuntimeWarning)
            g = [float(np.nanmean(tail[a])) for a in ("ax", "ay", "az")]
        return gravity_direction(*g)

    # --- health ------------------------------------------------------------------------------

    def health(self) -> Health:
        """Health now, with a warning in operator's words when something is wrong."""
        now = self.clock.now_ns()
        stats = self.decoder.stats
        model = self.sample_times
        delivered = model.delivered_hz(now) if model.samples else 0.0
        connected = self.transport.connected
        errors, drops = stats.checksum_errors, model.suspected_drops
        new_errors, new_drops = errors - self._reported[0], drops - self._reported[1]
        self._reported = (errors, drops)
        warnings: list[str] = []
        since_bytes = (now - (self._last_bytes_ns or self._opened_ns)) / 1e9
        since_frames = (now - (self._last_frame_ns or self._opened_ns)) / 1e9
        if not connected:
            warnings.append(
                "disconnected: check the cable, the power and the battery; reconnecting "
                f"every {RECONNECT_EVERY_S:g} s"
            )
        elif since_bytes > SILENT_S:
            warnings.append(
                f"silent for {since_bytes:.0f} s: no bytes at all. Is it switched on, asleep "
                "(BLE sensors sleep when still: move it), or is this the wrong port?"
            )
        elif since_frames > SILENT_S:
            warnings.append(
                f"bytes arrive but no valid frames for {since_frames:.0f} s: wrong baud rate "
                f"or framing? Run `daq probe {self.transport.url}`"
            )
        elif (
            model.samples
            and (now - self._opened_ns) / 1e9 > 3.0
            and delivered < RATE_TOLERANCE * self.configured_hz
        ):
            warnings.append(
                f"delivers {delivered:.0f} Hz of the {self.configured_hz:g} Hz expected: baud "
                "rate too low for the content, or the rate setting was not saved "
                "(`daq probe` / `daq config`)"
            )
        if new_errors > 0:
            warnings.append(
                f"{new_errors} checksum failures since the last report: loose cable, "
                "interference, or another program reading the same port"
            )
        if new_drops > 0:
            warnings.append(f"{new_drops} samples lost since the last report")
        return Health(
            placement=self.placement,
            t_ns=now,
            configured_hz=self.configured_hz,
            delivered_hz=float(delivered),
            frames=stats.frames,
            checksum_errors=errors,
            skipped_bytes=stats.bytes_skipped,
            suspected_drops=drops,
            connected=connected,
            message="; ".join(warnings),
        )

    def reconnect(self) -> None:
        """Reopen the transport; raises ``TransportError`` if the sensor is still gone."""
        self._last_reconnect_ns = self.clock.now_ns()
        self.transport.reopen()
        self._was_connected = True

    def close(self) -> None:
        """Close the transport."""
        self.transport.close()

    # --- registers ---------------------------------------------------------------------------

    def read_registers(self, reg: int, timeout_s: float = 1.0, tries: int = 3) -> tuple[int, ...]:
        """Values of registers ``reg``.. (4 on serial, 8 on BLE); raises ``TransportError``.

        Stream items that arrive meanwhile are kept for the next ``poll()``, so nothing is
        lost while waiting.
        """
        for _ in range(tries):
            self._replies.clear()
            self.decoder.expect_read(reg)
            self.transport.write(cmd.read_register(reg))
            deadline = self.clock.now_ns() + int(timeout_s * 1e9)
            while self.clock.now_ns() < deadline:
                self._held += self.poll(0.02)
                for reply in self._replies:
                    if reply.first_register in (reg, None):
                        self._replies.clear()
                        return reply.values
                if not self.transport.connected:
                    raise TransportError(f"{self.transport.url}: disconnected")
                self.clock.sleep(0.005)
        raise TransportError(
            f"{self.transport.url}: no answer to a read of register 0x{reg:02X} "
            f"({tries} tries): wrong baud rate, or not a WIT device?"
        )

    def read_device_id(self) -> str:
        """The device id (registers 0x7F-0x84) as 24 hex digits."""
        values = list(self.read_registers(cmd.REG_DEVICE_ID))
        if len(values) < DEVICE_ID_REGISTERS:
            values += list(self.read_registers(cmd.REG_DEVICE_ID + len(values)))
        return format_device_id(values[:DEVICE_ID_REGISTERS])

    def check_device_id(self) -> None:
        """Raise ``RigError`` unless the sensor reports the device id the rig file names."""
        if self.device_id is None:
            return
        try:
            found = self.read_device_id()
        except TransportError as exc:
            raise RigError(f"sensors.{self.placement}.device_id: cannot read it: {exc}") from None
        if found.upper() != self.device_id.upper():
            raise RigError(
                f"sensors.{self.placement}.device_id: expected {self.device_id.upper()} but "
                f"the sensor on {self.transport.url} is {found}. Sensors swapped, or ports "
                "renumbered? Use /dev/serial/by-id/ paths"
            )

    def _command(self, data: bytes, wait_s: float = 0.1) -> None:
        self.transport.write(data)
        self.clock.sleep(wait_s)
        self._held += self.poll(0.0)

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
            self.transport.set_baud(baud)
            self.clock.sleep(0.1)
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


class Rig:
    """The four sensors of the rig, polled together."""

    def __init__(
        self,
        sensors: dict[str, Sensor],
        clock: Clock,
        *,
        spec: str = "",
        world: SimWorld | None = None,
    ) -> None:
        self.sensors = sensors
        self.clock = clock
        self.spec = spec
        self.world = world

    def poll(self, timeout_s: float = 0.0) -> list[StreamItem]:
        """Items of every sensor; waits ``timeout_s`` on the clock when none had anything."""
        items: list[StreamItem] = []
        for s in self.sensors.values():
            items += s.poll(0.0)
        if not items and timeout_s > 0:
            self.clock.sleep(timeout_s)
            for s in self.sensors.values():
                items += s.poll(0.0)
        return items

    def flush(self) -> list[StreamItem]:
        """Samples still held back by the sensors."""
        items: list[StreamItem] = []
        for s in self.sensors.values():
            items += s.flush()
        return items

    def health(self) -> list[Health]:
        """Health of each sensor, in placement order."""
        return [s.health() for s in self.sensors.values()]

    def close(self) -> None:
        """Close every transport."""
        for s in self.sensors.values():
            s.close()

    def metadata(self) -> dict[str, str]:
        """The rig as recorded in a session: spec, and URL, rate and device id per sensor."""
        md = {"spec": self.spec, "placements": ",".join(self.sensors)}
        for p, s in self.sensors.items():
            md[f"{p}.url"] = s.transport.url
            md[f"{p}.configured_hz"] = f"{s.configured_hz:g}"
            dev = getattr(getattr(s.transport, "device", None), "device_id", None)
            device_id = s.device_id or (dev if isinstance(dev, str) else None)
            if device_id:
                md[f"{p}.device_id"] = device_id
        return md

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- rig files ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class SensorSpec:
    """One ``[sensors.PLACEMENT]`` table of a rig file."""

    placement: str
    url: str
    rate_hz: float
    device_id: str | None = None


def _rate(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise RigError(f"{key}: must be a positive number of Hz, not {value!r}")
    return float(value)


def parse_rig_file(path: str | Path) -> list[SensorSpec]:
    """Read and check a rig file; ``RigError`` names the key and the reason."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RigError(f"{p}: no such rig file (or use --rig sim)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RigError(f"{p}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise RigError(f"{p}: not valid TOML: {exc}") from None
    unknown = set(doc) - {"name", "rate_hz", "sensors"}
    if unknown:
        raise RigError(f"{p}: {sorted(unknown)[0]}: unknown key (expected rate_hz, sensors)")
    default_rate = _rate(doc.get("rate_hz", DEFAULT_RATE_HZ), f"{p}: rate_hz")
    sensors = doc.get("sensors")
    if not isinstance(sensors, dict):
        raise RigError(f"{p}: sensors: missing; add a [sensors.PLACEMENT] table per sensor")
    for name in sensors:
        if name not in PLACEMENTS:
            raise RigError(
                f"{p}: sensors.{name}: unknown placement; expected {', '.join(PLACEMENTS)}"
            )
    specs: list[SensorSpec] = []
    seen_urls: dict[str, str] = {}
    for placement in PLACEMENTS:
        key = f"{p}: sensors.{placement}"
        table = sensors.get(placement)
        if not isinstance(table, dict):
            raise RigError(f"{key}: missing; the rig needs all of {', '.join(PLACEMENTS)}")
        bad = set(table) - {"url", "rate_hz", "device_id"}
        if bad:
            raise RigError(
                f"{key}.{sorted(bad)[0]}: unknown key (expected url, rate_hz, device_id)"
            )
        url = table.get("url")
        if not isinstance(url, str) or "://" not in url:
            raise RigError(f"{key}.url: missing or not a URL such as serial:///dev/ttyUSB0")
        scheme = url.partition("://")[0]
        if scheme not in SCHEMES:
            raise RigError(f"{key}.url: unknown scheme {scheme!r}; expected {', '.join(SCHEMES)}")
        if url in seen_urls:
            raise RigError(f"{key}.url: {url} is also sensors.{seen_urls[url]}")
        seen_urls[url] = placement
        device_id = table.get("device_id")
        if device_id is not None:
            ok = isinstance(device_id, str) and len(device_id) == 4 * DEVICE_ID_REGISTERS
            if not ok or any(c not in "0123456789abcdefABCDEF" for c in str(device_id)):
                raise RigError(f"{key}.device_id: must be 24 hex digits, not {device_id!r}")
        rate = _rate(table.get("rate_hz", default_rate), f"{key}.rate_hz")
        specs.append(SensorSpec(placement, url, rate, device_id))
    return specs


def parse_rig_spec(spec: str) -> list[SensorSpec] | None:
    """The sensors of a rig file, or None for ``sim`` / ``sim:SEED``; opens no sensor.

    Raises ``RigError`` naming the key and the reason.
    """
    if spec == "sim" or spec.startswith("sim:"):
        if spec != "sim" and not spec[4:].isdigit():
            raise RigError(f"{spec}: expected sim or sim:SEED with an integer SEED")
        return None
    return parse_rig_file(spec)


def load_rig(spec: str, clock: Clock, *, world: SimWorld | None = None) -> Rig:
    """Open the rig of ``spec``: a rig TOML file, ``sim`` or ``sim:SEED``.

    For ``sim`` specs the sensors are ``sim://`` transports on ``world`` (a plain
    ``SimWorld`` when none is given; the CLI injects one with model physics). Raises
    ``RigError`` for a bad file, a sensor that cannot be opened or a wrong device id.
    """
    specs = parse_rig_spec(spec)
    if specs is None:
        if world is None:
            from daq.sim import SimWorld

            world = SimWorld(clock, subject_seed=None if spec == "sim" else int(spec[4:]))
        specs = [SensorSpec(p, f"sim://{p}", world.rate_hz) for p in PLACEMENTS]
    sensors: dict[str, Sensor] = {}
    try:
        for s in specs:
            try:
                transport = open_transport(s.url, clock, world=world)
            except TransportError as exc:
                raise RigError(f"{spec}: sensors.{s.placement}.url: {exc}") from None
            sensor = Sensor(s.placement, transport, s.rate_hz, s.device_id, clock=clock)
            sensors[s.placement] = sensor
            try:
                sensor.check_device_id()
            except RigError as exc:
                raise RigError(f"{spec}: {exc}") from None
    except BaseException:
        for opened in sensors.values():
            opened.close()
        raise
    return Rig(sensors, clock, spec=spec, world=world)
