"""The session recorder: a ``Bus`` subscriber that writes one crash-safe MCAP file.

Crash safety: MCAP only puts messages on disk when a chunk closes. The writer closes the chunk
whenever ``chunk_seconds`` of session time have passed since the last one (mcap's own
``chunk_size`` limit also closes it), then flushes and fsyncs the file. A crash therefore loses
at most the open chunk (about ``chunk_seconds`` of data); the reader reads every complete one.

Layout (format 2): each placement's sample batches, events+health, and raw+preview go into
chunks of their own (``schemas.chunk_group``), so readers skip what they do not need. The
chunks are assembled here rather than by mcap's chunk builder: a message costs one tuple
append, and records, message indexes and statistics are built with numpy per chunk.
"""

from __future__ import annotations

import bisect
import contextlib
import errno
import json
import os
import struct
import time
import zlib
from collections.abc import Iterable
from typing import IO, TYPE_CHECKING, Any, cast

import numpy as np
import zstandard
from mcap.records import ChunkIndex
from mcap.writer import CompressionType, Writer

from daq.session import schemas
from daq.stream import Event, Health, RawChunk, SampleBatch, StreamItem

if TYPE_CHECKING:
    from daq.session.reader import Session

# Large enough that the time rule, not the size rule, usually closes chunks (4 x 1.6 kHz
# writes ~0.25 MB/s uncompressed).
CHUNK_SIZE_BYTES = 4 * 1024 * 1024

_OP_MESSAGE, _OP_CHUNK, _OP_MESSAGE_INDEX = 5, 6, 7
# opcode, record length, channel id, sequence, log time, publish time
_MSG_HEAD = struct.Struct("<BQHIQQ")
# opcode, record length, start, end, uncompressed size, crc, length of the compression name
_CHUNK_HEAD = struct.Struct("<BQQQQII")
_MSG_DTYPE = np.dtype([("op", "u1"), ("length", "<u8"), ("cid", "<u2"), ("seq", "<u4"),
                       ("log", "<u8"), ("pub", "<u8")])  # packed: the same 31 bytes
# opcode, record length, channel id, length of the (log time, offset) pairs
_MI_HEAD = struct.Struct("<BQHI")
# zstd levels: 3 (what mcap's own writer uses) for samples, events and health, which every
# analysis reads; 1 for raw bytes and preview, the lossless record that is rarely read back,
# where level 3 costs ~0.3 ms more per session-second for ~5 % fewer bytes.
ZSTD_LEVEL = 3
ZSTD_LEVEL_BULK = 1


class _OpenChunk:
    """Messages of one chunk group (see ``schemas.chunk_group``) since its last chunk."""

    def __init__(self, compressor: Any) -> None:
        self.compressor = compressor
        #: (channel id, sequence, log time, publish time, data) per message
        self.messages: list[tuple[int, int, int, int, bytes]] = []
        self.size = 0  #: bytes of the message records
        self.first_ns = 0  #: log time of the first message


class SessionWriteError(Exception):
    """Writing the session file failed (for example a full disk); the message says how much
    of the file is readable."""


class SessionWriter:
    """Records stream items to ``path`` (a path or a binary file object).

    Use it as a critical ``Bus`` subscriber: ``bus.subscribe(writer, critical=True)``.
    Every write error is raised as :class:`SessionWriteError`, never anything else.
    """

    def __init__(
        self,
        path: str | os.PathLike[str] | IO[bytes],
        *,
        chunk_seconds: float = 1.0,
        fsync: bool = True,
    ) -> None:
        self._fsync = fsync
        self._chunk_ns = round(chunk_seconds * 1e9)
        self._error: SessionWriteError | None = None
        self._closed = False
        self._owns_file = not hasattr(path, "write")
        self._name = str(path) if self._owns_file else str(getattr(path, "name", "<stream>"))
        self._channels: dict[str, int] = {}
        self._topic_of: dict[int, str] = {}
        self._schema_ids: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._next_preview_ns: dict[str, int] = {}
        self._preview_step_ns = int(1e9 / schemas.PREVIEW_RATE_HZ)
        self._chunk_start_ns: int | None = None  # session time of the open chunk's first item
        self._last_t_ns = 0
        self._safe_t_ns: int | None = None  # session time up to which the file is on disk
        self._safe_bytes = 0
        self._pending = False
        self._last_fsync = 0.0
        if self._owns_file:
            try:
                self._file: IO[bytes] = open(os.fspath(path), "wb")  # type: ignore[arg-type]  # noqa: SIM115
            except OSError as exc:  # nothing recorded yet, so nothing to be readable
                raise SessionWriteError(
                    f"cannot create {self._name}: {exc.strerror or exc}") from exc
        else:
            self._file = path  # type: ignore[assignment]
        try:
            self._mcap = Writer(
                self._file, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.ZSTD
            )
            # mcap's add_message costs ~20 us in Python record building; a 3 h fast run writes
            # millions of messages, so with mcap 1.6's internals present we append the same
            # bytes directly (tests pin that both paths give identical files).
            self._fast = all(
                hasattr(self._mcap, a)
                for a in ("_Writer__chunk_builder", "_Writer__statistics", "_Writer__flush",
                          "_Writer__record_builder", "_Writer__stream",
                          "_Writer__chunk_indices", "_Writer__enable_crcs")
            )
            self._zstd = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
            self._zstd_bulk = zstandard.ZstdCompressor(level=ZSTD_LEVEL_BULK)
            self._groups: dict[str, _OpenChunk] = {}
            self._group_of: dict[int, _OpenChunk] = {}
            library = f"{schemas.LIBRARY_PREFIX}/{schemas.FORMAT_VERSION}"
            self._mcap.start(profile=schemas.PROFILE, library=library)
            self._sync()
        except OSError as exc:
            raise self._fail(exc) from exc

    # -- public API ---------------------------------------------------------------------------

    def __call__(self, item: StreamItem) -> None:
        """Record one stream item (``RawChunk``, ``SampleBatch``, ``Event`` or ``Health``)."""
        if self._error is None and not self._closed and type(item) is RawChunk:
            # The most frequent item, kept to one Python call before the bytes are appended.
            try:
                data = item.data if type(item.data) is bytes else bytes(item.data)
                self._add_encoded(schemas.RAW_PREFIX + item.placement, item.t_host_ns,
                                  item.t_host_ns, data)
            except SessionWriteError:
                raise
            except OSError as exc:
                raise self._fail(exc) from exc
            except Exception as exc:
                raise SessionWriteError(f"could not record to {self._name}: {exc}") from exc
            return
        self._guard(self._write_item, item)

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        """Add a metadata record; values are stored as strings."""
        self._guard(self._add_metadata, name, {str(k): str(v) for k, v in data.items()})

    def add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        """Add an attachment (for example the protocol's full text)."""
        self._guard(self._add_attachment, name, media_type, bytes(data))

    def add_encoded(self, topic: str, log_time_ns: int, publish_time_ns: int, data: bytes) -> None:
        """Write an already encoded message on a session topic (copying between files)."""
        self._guard(self._add_encoded, topic, log_time_ns, publish_time_ns, bytes(data))

    def flush(self) -> None:
        """Close the open chunk and put everything on disk (fsync) now."""
        self._guard(self._flush_chunk, True)

    def copy_trials_from(self, session: Session, trial_ids: Iterable[str]) -> int:
        """Copy kept trials of an earlier session (for ``--resume``); return their end, ns.

        For each id, the last completed attempt is copied: its trial events and every sample,
        raw, preview and health message between its prompt and its trial_end. Times are kept as
        they were, so the resumed run must stamp its own items after the returned time.
        """
        wanted = set(trial_ids)
        records = {}
        for rec in session.trials():
            if rec.trial_id in wanted and rec.status == "completed":
                records[rec.trial_id] = rec
        windows = sorted((r.start_ns, r.end_ns, r.trial_id) for r in records.values())
        end_ns = max((w[1] for w in windows), default=0)
        if not windows:
            return end_ns

        def keep(topic: str, log_time: int, data: memoryview) -> bool:
            for start, end, tid in windows:
                if start <= log_time <= end:
                    if topic != schemas.EVENTS_TOPIC:
                        return True
                    return bool(json.loads(bytes(data)).get("trial_id") == tid)
            return False

        def copy() -> None:
            for topic, log_time, publish_time, data in session.iter_encoded():
                if keep(topic, log_time, data):
                    self._add_encoded(topic, log_time, publish_time, bytes(data))

        self._guard(copy)
        return end_ns

    def close(self) -> None:
        """Finish the file (summary and footer) and close it. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        if self._error is not None:
            self._close_quietly()
            return
        try:
            if self._fast:
                self._finalize_chunk_fast()
            self._mcap.finish()  # type: ignore[no-untyped-call]
            self._sync()
            if self._owns_file:
                self._file.close()
        except OSError as exc:
            err = self._fail(exc)
            self._close_quietly()
            raise err from exc

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals ----------------------------------------------------------------------------

    def _guard(self, fn: Any, *args: Any) -> None:
        if self._error is not None:
            raise self._error
        if self._closed:
            raise SessionWriteError(f"session file {self._name} is already closed")
        try:
            fn(*args)
        except SessionWriteError:
            raise
        except OSError as exc:
            raise self._fail(exc) from exc
        except Exception as exc:  # the recorder must only ever raise SessionWriteError
            raise SessionWriteError(f"could not record to {self._name}: {exc}") from exc

    def _fail(self, exc: OSError) -> SessionWriteError:
        what = "disk full" if exc.errno == errno.ENOSPC else f"write error ({exc.strerror or exc})"
        if self._safe_t_ns is None:
            upto = "the first second of data"
        else:
            upto = f"session time {self._safe_t_ns / 1e9:.1f} s ({self._safe_bytes} bytes)"
        self._error = SessionWriteError(
            f"{what} while writing {self._name}: the file is readable up to {upto}"
        )
        return self._error

    def _close_quietly(self) -> None:
        if self._owns_file:
            # The disk is full: the buffered tail is lost, the chunks before it are not.
            with contextlib.suppress(OSError):
                self._file.close()

    def _sync(self, *, force: bool = True) -> None:
        self._file.flush()
        now = time.monotonic()
        # On a real rig session time is wall time, so this fsyncs every chunk. A --fast run
        # makes chunks far faster than the disk can fsync them: there, at most one fsync per
        # chunk_seconds of wall time (a killed process loses nothing already flushed).
        if not force and now - self._last_fsync < self._chunk_ns / 1e9:
            self._safe_bytes = self._file.tell()
            return
        self._last_fsync = now
        if self._fsync and hasattr(self._file, "fileno"):
            try:
                os.fsync(self._file.fileno())
            except (AttributeError, ValueError, OSError) as exc:
                if isinstance(exc, OSError) and exc.errno not in (errno.EINVAL, errno.EBADF):
                    raise
        self._safe_bytes = self._file.tell()

    def _flush_chunk(self, force: bool = False) -> None:
        if self._pending:
            if self._fast:
                self._finalize_chunk_fast()
            self._mcap.flush()  # type: ignore[no-untyped-call]  # closes the chunk in progress (mcap >= 1.6)
        self._sync(force=force)
        self._pending = False
        self._safe_t_ns = self._last_t_ns
        self._chunk_start_ns = None

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            encoding, schema_name, meta = schemas.channel_spec(topic)
            schema_id = 0
            if schema_name is not None:
                schema_id = self._schema_ids.get(schema_name, 0)
                if not schema_id:
                    body = json.dumps(schemas.JSON_SCHEMAS[schema_name]).encode()
                    schema_id = self._mcap.register_schema(schema_name, "jsonschema", body)
                    self._schema_ids[schema_name] = schema_id
            cid = self._mcap.register_channel(topic, encoding, schema_id, meta)
            self._channels[topic] = cid
            self._topic_of[cid] = topic
        return cid

    def _add_encoded(self, topic: str, log_time: int, publish_time: int, data: bytes) -> None:
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._channel(topic)
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        log_time, publish_time = int(log_time), int(publish_time)
        if self._fast:
            # _add_message_fast, inlined: this runs ~600 times per second of session.
            g = self._group_of.get(cid)
            if g is None or not g.messages:
                self._add_message_fast(cid, log_time, data, publish_time, seq)
            else:
                g.messages.append((cid, seq, log_time, publish_time, data))
                g.size += 31 + len(data)
                if g.size > CHUNK_SIZE_BYTES:
                    self._finalize_group(g)
        else:
            self._mcap.add_message(cid, log_time, data, publish_time, seq)
        self._pending = True
        last = self._last_t_ns
        if log_time > last or publish_time > last:
            self._last_t_ns = last = max(log_time, publish_time)
        if self._chunk_start_ns is None:
            self._chunk_start_ns = log_time
        elif last - self._chunk_start_ns >= self._chunk_ns:
            self._flush_chunk()

    def _add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._mcap.add_metadata(name, data)
        self._sync()

    def _add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        self._mcap.add_attachment(0, self._last_t_ns, name, media_type, data)
        self._sync()

    def _add_message_fast(
        self, cid: int, log_time: int, data: bytes, publish_time: int, seq: int
    ) -> None:
        """What ``mcap.Writer.add_message`` does in mcap 1.6, but into this channel's own
        open chunk (see ``schemas.chunk_group``). Record bytes, message index and statistics
        are built with numpy when the chunk closes (:meth:`_finalize_group`)."""
        g = self._group_of.get(cid)
        if g is None:
            key = schemas.chunk_group(self._topic_of[cid])
            g = self._groups.get(key)
            if g is None:
                g = self._groups[key] = _OpenChunk(
                    self._zstd_bulk if key == schemas.BULK_GROUP else self._zstd)
            self._group_of[cid] = g
        if not g.messages:
            g.first_ns = log_time
        g.messages.append((cid, seq, log_time, publish_time, data))
        g.size += 31 + len(data)
        if g.size > CHUNK_SIZE_BYTES:
            self._finalize_group(g)

    def _finalize_chunk_fast(self) -> None:
        """Close every open chunk, the one with the earliest message first."""
        for g in sorted(self._groups.values(), key=lambda g: g.first_ns):
            self._finalize_group(g)

    def _finalize_group(self, g: _OpenChunk) -> None:
        """mcap 1.6's ``Writer.__finalize_chunk`` for one open chunk, with the message indexes
        and statistics built from numpy arrays instead of one Python call per message."""
        n = len(g.messages)
        if n == 0:
            return
        w: Any = self._mcap
        st = w._Writer__statistics
        cb = w._Writer__chunk_builder
        rb = w._Writer__record_builder
        if cb.record_writer.count:
            # Channel and schema records that mcap put in its own chunk builder go between
            # chunks, before every message of their channel, so a reader finds them without
            # decompressing chunks it does not need.
            rb.write(cb.record_writer.end())
        cid_t, seq_t, log_t, pub_t, datas = zip(*g.messages, strict=True)
        g.messages, g.size = [], 0
        times = np.array(log_t, dtype=np.uint64)
        cids = np.array(cid_t, dtype=np.uint16)
        lens = np.fromiter(map(len, datas), dtype=np.uint64, count=n)
        head = np.empty(n, dtype=_MSG_DTYPE)
        head["op"] = _OP_MESSAGE
        head["length"] = lens + 22
        head["cid"] = cids
        head["seq"] = seq_t
        head["log"] = times
        head["pub"] = pub_t
        heads = memoryview(head.tobytes())
        w31 = _MSG_HEAD.size
        parts: list[Any] = [None] * (2 * n)
        parts[0::2] = [heads[i : i + w31] for i in range(0, n * w31, w31)]
        parts[1::2] = datas
        chunk_data = b"".join(parts)
        offs = np.zeros(n, dtype=np.uint64)
        np.cumsum(lens[:-1] + w31, out=offs[1:])
        t_min, t_max = int(times.min()), int(times.max())
        st.message_start_time = t_min if st.message_count == 0 else min(
            t_min, st.message_start_time)
        st.message_end_time = max(t_max, st.message_end_time)
        st.message_count += n
        st.chunk_count += 1
        # Channels in order of their first message, as mcap's dicts order them.
        uniq, first, counts = np.unique(cids, return_index=True, return_counts=True)
        order = np.argsort(first, kind="stable")
        for i in order:
            st.channel_message_counts[int(uniq[i])] += int(counts[i])
        compressed: bytes = g.compressor.compress(chunk_data)
        crc = zlib.crc32(chunk_data) if w._Writer__enable_crcs else 0
        w._Writer__flush()
        chunk_start = w._Writer__stream.tell()
        rb.write(_CHUNK_HEAD.pack(_OP_CHUNK, 8 + 8 + 8 + 4 + 4 + 4 + 8 + len(compressed), t_min,
                                  t_max, len(chunk_data), crc, 4)
                 + b"zstd" + struct.pack("<Q", len(compressed)))
        rb.write(compressed)
        chunk_length = rb.count
        w._Writer__flush()
        mi_start = w._Writer__stream.tell()
        index = ChunkIndex(
            message_start_time=t_min, message_end_time=t_max, chunk_start_offset=chunk_start,
            chunk_length=chunk_length, message_index_offsets={}, message_index_length=0,
            compression="zstd", compressed_size=len(compressed),
            uncompressed_size=len(chunk_data),
        )
        pairs = np.empty((n, 2), dtype="<u8")
        for i in order:
            cid = int(uniq[i])
            sel = cids == cid
            m = int(counts[i])
            pairs[:m, 0] = times[sel]
            pairs[:m, 1] = offs[sel]
            index.message_index_offsets[cid] = mi_start + rb.count
            rb.write(_MI_HEAD.pack(_OP_MESSAGE_INDEX, 2 + 4 + 16 * m, cid, 16 * m))
            rb.write(pairs[:m].tobytes())
        index.message_index_length = rb.count
        w._Writer__flush()
        w._Writer__chunk_indices.append(index)

    def _write_item(self, item: StreamItem) -> None:
        # Exact-type dispatch: isinstance chains cost more than the rest of a raw message.
        kind = type(item)
        if kind is RawChunk:
            r = cast(RawChunk, item)
            data = r.data if type(r.data) is bytes else bytes(r.data)
            self._add_encoded(schemas.RAW_PREFIX + r.placement, r.t_host_ns, r.t_host_ns, data)
        elif kind is SampleBatch:
            self._write_batch(cast(SampleBatch, item))
        elif kind is Event:
            ev = cast(Event, item)
            self._add_encoded(schemas.EVENTS_TOPIC, ev.t_ns, ev.t_ns, schemas.encode_event(ev))
        elif kind is Health:
            h = cast(Health, item)
            self._add_encoded(schemas.HEALTH_TOPIC, h.t_ns, h.t_ns, schemas.encode_health(h))
        elif isinstance(item, (RawChunk, SampleBatch, Event, Health)):
            self._write_item_slow(item)  # a subclass
        else:
            raise TypeError(f"not a stream item: {type(item).__name__}")

    def _write_item_slow(self, item: StreamItem) -> None:
        if isinstance(item, RawChunk):
            self._add_encoded(schemas.RAW_PREFIX + item.placement, item.t_host_ns,
                              item.t_host_ns, bytes(item.data))
        elif isinstance(item, SampleBatch):
            self._write_batch(item)
        elif isinstance(item, Event):
            self._add_encoded(schemas.EVENTS_TOPIC, item.t_ns, item.t_ns,
                              schemas.encode_event(item))
        else:
            self._add_encoded(schemas.HEALTH_TOPIC, item.t_ns, item.t_ns,
                              schemas.encode_health(item))

    def _write_batch(self, batch: SampleBatch) -> None:
        n = len(batch)
        if n == 0:
            return
        t_ns = np.asarray(batch.t_ns, dtype=np.int64)
        times = t_ns.tolist()
        data = schemas.encode_samples(batch.first_index, t_ns, batch.columns)
        rows = self._preview_rows(batch.placement, times)
        # Preview messages go first: their times lie inside the batch, and the chunk rule
        # below looks at the batch's last time.
        if rows:
            topic = schemas.PREVIEW_PREFIX + batch.placement
            names = tuple(batch.columns)
            cols = list(batch.columns.values())
            for i in rows:
                t = times[i]
                msg = schemas.encode_preview_row(t, names, [float(c[i]) for c in cols])
                self._add_encoded(topic, t, t, msg)
        self._add_encoded(schemas.SAMPLES_PREFIX + batch.placement, times[0], times[-1], data)

    def _preview_rows(self, placement: str, times: list[int]) -> list[int]:
        """Rows of this batch the ~PREVIEW_RATE_HZ preview takes: the first sample at or
        after each preview tick. Plain Python: a batch gives only one to five rows."""
        nxt = self._next_preview_ns.get(placement, times[0])
        rows: list[int] = []
        last = times[-1]
        step = self._preview_step_ns
        while nxt <= last:
            i = bisect.bisect_left(times, nxt)
            rows.append(i)
            nxt = max(nxt + step, times[i] + 1)
        self._next_preview_ns[placement] = nxt
        return rows
