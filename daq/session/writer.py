"""The session recorder: a ``Bus`` subscriber that writes one crash-safe MCAP file.

Crash safety: MCAP only puts messages on disk when a chunk closes. The writer closes the chunk
whenever ``chunk_seconds`` of session time have passed since the last one (mcap's own
``chunk_size`` limit also closes it), then flushes and fsyncs the file. A crash therefore loses
at most the open chunk (about ``chunk_seconds`` of data); the reader reads every complete one.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import struct
import time
from collections.abc import Iterable
from typing import IO, TYPE_CHECKING, Any

import numpy as np
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from daq.session import schemas
from daq.stream import Event, Health, RawChunk, SampleBatch, StreamItem

if TYPE_CHECKING:
    from daq.session.reader import Session

# Large enough that the time rule, not the size rule, usually closes chunks (4 x 1.6 kHz
# writes ~0.25 MB/s uncompressed).
CHUNK_SIZE_BYTES = 4 * 1024 * 1024

_OP_MESSAGE = 5
# opcode, record length, channel id, sequence, log time, publish time
_MSG_HEAD = struct.Struct("<BQHIQQ")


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
        try:
            if self._owns_file:
                self._file: IO[bytes] = open(os.fspath(path), "wb")  # type: ignore[arg-type]  # noqa: SIM115
            else:
                self._file = path  # type: ignore[assignment]
            self._mcap = Writer(
                self._file, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.ZSTD
            )
            # mcap's add_message costs ~20 us in Python record building; a 3 h fast run writes
            # millions of messages, so with mcap 1.6's internals present we append the same
            # bytes directly (tests pin that both paths give identical files).
            self._fast = all(
                hasattr(self._mcap, a)
                for a in ("_Writer__chunk_builder", "_Writer__statistics",
                          "_Writer__maybe_finalize_chunk")
            )
            library = f"{schemas.LIBRARY_PREFIX}/{schemas.FORMAT_VERSION}"
            self._mcap.start(profile=schemas.PROFILE, library=library)
            self._sync()
        except OSError as exc:
            raise self._fail(exc) from exc

    # -- public API ---------------------------------------------------------------------------

    def __call__(self, item: StreamItem) -> None:
        """Record one stream item (``RawChunk``, ``SampleBatch``, ``Event`` or ``Health``)."""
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
        return cid

    def _add_encoded(self, topic: str, log_time: int, publish_time: int, data: bytes) -> None:
        cid = self._channel(topic)
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        if self._fast:
            self._add_message_fast(cid, int(log_time), data, int(publish_time), seq)
        else:
            self._mcap.add_message(cid, int(log_time), data, int(publish_time), seq)
        self._pending = True
        self._last_t_ns = max(self._last_t_ns, int(log_time), int(publish_time))
        if self._chunk_start_ns is None:
            self._chunk_start_ns = int(log_time)
        elif self._last_t_ns - self._chunk_start_ns >= self._chunk_ns:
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
        """What ``mcap.Writer.add_message`` does in mcap 1.6 (chunked), without the per-field
        Python calls: statistics, chunk times, message index, the record bytes."""
        w: Any = self._mcap
        st = w._Writer__statistics
        if st.message_count == 0:
            st.message_start_time = log_time
        else:
            st.message_start_time = min(log_time, st.message_start_time)
        st.message_end_time = max(log_time, st.message_end_time)
        st.channel_message_counts[cid] += 1
        st.message_count += 1
        cb = w._Writer__chunk_builder
        if cb.num_messages == 0:
            cb.message_start_time = log_time
        else:
            cb.message_start_time = min(cb.message_start_time, log_time)
        cb.message_end_time = max(cb.message_end_time, log_time)
        index = cb.message_indices.get(cid)
        if not index:
            index = cb.message_indices[cid] = MessageIndex(channel_id=cid, records=[])
        buf = cb.record_writer._buffer
        index.records.append((log_time, buf.tell()))
        cb.num_messages += 1
        buf.write(_MSG_HEAD.pack(_OP_MESSAGE, 22 + len(data), cid, seq, log_time, publish_time))
        buf.write(data)
        w._Writer__maybe_finalize_chunk()

    def _write_item(self, item: StreamItem) -> None:
        if isinstance(item, RawChunk):
            topic = schemas.RAW_PREFIX + item.placement
            self._add_encoded(topic, item.t_host_ns, item.t_host_ns, bytes(item.data))
        elif isinstance(item, SampleBatch):
            self._write_batch(item)
        elif isinstance(item, Event):
            self._add_encoded(schemas.EVENTS_TOPIC, item.t_ns, item.t_ns,
                              schemas.encode_event(item))
        elif isinstance(item, Health):
            self._add_encoded(schemas.HEALTH_TOPIC, item.t_ns, item.t_ns,
                              schemas.encode_health(item))
        else:
            raise TypeError(f"not a stream item: {type(item).__name__}")

    def _write_batch(self, batch: SampleBatch) -> None:
        n = len(batch)
        if n == 0:
            return
        t_ns = np.asarray(batch.t_ns, dtype=np.int64)
        first, last = int(t_ns[0]), int(t_ns[-1])
        data = schemas.encode_samples(batch.first_index, t_ns, batch.columns)
        preview = self._preview_rows(batch.placement, t_ns)
        # Preview messages go first: their times lie inside the batch, and the chunk rule
        # below looks at the batch's last time.
        if preview:
            names = list(batch.columns)
            topic = schemas.PREVIEW_PREFIX + batch.placement
            cols = [batch.columns[k] for k in names]
            for i in preview:
                t = int(t_ns[i])
                row = [float(c[i]) for c in cols]
                self._add_encoded(topic, t, t, schemas.encode_preview(t, names, row))
        self._add_encoded(schemas.SAMPLES_PREFIX + batch.placement, first, last, data)

    def _preview_rows(self, placement: str, t_ns: np.ndarray[Any, Any]) -> list[int]:
        nxt = self._next_preview_ns.get(placement, int(t_ns[0]))
        rows: list[int] = []
        last = int(t_ns[-1])
        while nxt <= last:
            i = int(np.searchsorted(t_ns, nxt))
            rows.append(i)
            nxt = max(nxt + self._preview_step_ns, int(t_ns[i]) + 1)
        self._next_preview_ns[placement] = nxt
        return rows
