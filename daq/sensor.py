"""One sensor: the reads of its transport turned into stream items, and its health.

A ``Sensor`` turns the reads of one transport into stream items: every read as a ``RawChunk``
(the truth, kept for re-decoding) and the decoded samples as ``SampleBatch``es of 10-100 ms
whose times come from the sensor's ``SampleTimeModel``. It also watches its own health and says,
in an operator's words, what is wrong: a rate below the configured one, rising checksum
failures, silence (with a guess at why), a disconnect. Its registers are read and written by
the WIT driver (``Sensor.device``, ``daq.wit.device``) through the sensor's own stream, so
samples that arrive meanwhile are kept.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import warnings

import numpy as np
from numpy.typing import NDArray

from daq.clock import Clock
from daq.sample_times import SampleTimeModel
from daq.stream import Health, RawChunk, SampleBatch, StreamItem
from daq.transports import Transport, TransportError
from daq.wit.decoder import Decoder, RegisterReply
from daq.wit.device import TransportLink, WitDevice

SILENT_S = 2.0  #: no bytes (or no valid frames) for this long means a silent sensor, s
RECONNECT_EVERY_S = 2.0  #: how often a lost sensor is retried, s
RATE_TOLERANCE = 0.95  #: delivered below this fraction of the configured rate is a warning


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


class Sensor(TransportLink):
    """One sensor of the rig: its transport, decoder, sample-time model and health.

    ``configured_hz`` is the rate the sensor should deliver; ``device_id`` (24 hex digits) is
    the one its rig file names (``daq.rig`` checks it). ``clock`` defaults to the transport's
    clock. A sensor is the ``RegisterPort`` of its own register driver, ``device``.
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
        #: register replies not yet taken by the driver
        self.replies: list[RegisterReply] = []
        self.device = WitDevice(self)
        self._opened_ns = self.clock.now_ns()
        self._last_bytes_ns: int | None = None
        self._last_frame_ns: int | None = None
        self._last_reconnect_ns = self._opened_ns
        self._reported = (0, 0)  # checksum errors, drops at the last health()
        self._was_connected = True
        #: latest value of every column, physical units (for the live display)
        self.last_values: dict[str, float] = {}
        self._gravity_tail: dict[str, NDArray[np.float32]] = {}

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
        # one decoder call per poll, not per read: the decoder's cost is mostly per call
        dec, n_per_read = self.decoder.feed_reads([d for _, d in reads])
        self.replies.extend(dec.replies)
        self._last_bytes_ns = reads[-1][0]
        if len(dec.frames):
            self._last_frame_ns = reads[-1][0]
        if dec.n_samples:
            # each sample is due at the read that completed its frame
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
        tail = self._gravity_tail
        if len(tail) < 3:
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

    # --- the driver's port (daq.wit.device.RegisterPort; the rest from TransportLink) -----------

    def pump(self, timeout_s: float) -> None:
        """Poll while the driver waits; the items are kept for the next ``poll()``."""
        self._held += self.poll(timeout_s)
