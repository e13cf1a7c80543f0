"""The session recorder: a ``Bus`` subscriber that writes one crash-safe MCAP file.

Crash safety: MCAP only puts messages on disk when a chunk closes. The writer closes its open
chunks whenever ``chunk_seconds`` of session time have passed since they began (or one reaches
4 MiB), then flushes and fsyncs the file. A crash therefore loses at most the open chunks
(about ``chunk_seconds`` of data); the reader reads every complete one.

Layout (format 3, docs/session-format.md): each placement's sample batches, raw bytes, the
preview, and events+health+metadata copies go into chunks of their own
(``schemas.chunk_group``), so readers skip what they do not need. The file is written record
by record (``records.McapOut``, public mcap API only) with every CRC MCAP has: chunks,
attachments, the data section and the summary. Every metadata record also has a copy in a
CRC-checked chunk (``/metadata``), and at close a ``sensors`` record says what the sample
batches hold, so opening a complete file reads no sample chunk.
"""

from __future__ import annotations

import bisect
import contextlib
import errno
import json
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import IO, TYPE_CHECKING, Any, cast

import numpy as np
import zstandard

from daq.session import schemas
from daq.session.counts import BatchCounter, Windows, losses_to_text
from daq.session.mcap_out import McapOut
from daq.stream import Event, Health, RawChunk, SampleBatch, StreamItem

if TYPE_CHECKING:
    from daq.session.reader import Message, Session

# Large enough that the time rule, not the size rule, usually closes chunks (4 x 1.6 kHz
# writes ~0.25 MB/s uncompressed).
CHUNK_SIZE_BYTES = 4 * 1024 * 1024
_MSG_OVERHEAD = 31  # bytes of a message record besides its data


class _OpenChunk:
    """Messages of one chunk group (see ``schemas.chunk_group``) since its last chunk."""

    def __init__(self, compressor: Any, placement: str | None) -> None:
        self.compressor = compressor
        self.placement = placement  #: for a samples group: whose batches it counts
        #: (channel id, sequence, log time, publish time, data) per message
        self.messages: list[tuple[int, int, int, int, bytes]] = []
        self.size = 0  #: bytes of the message records
        self.first_ns = 0  #: log time of the first message


@dataclass
class CopyResult:
    """What a copy from another session wrote: messages per topic, and the copied span."""

    messages: dict[str, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int = 0
    windows: list[tuple[int, int]] = field(default_factory=list)  #: resume: kept trials
    trial_ids: list[str] = field(default_factory=list)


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
        self._owns_file = isinstance(path, str | os.PathLike)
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
        self._groups: dict[str, _OpenChunk] = {}
        self._group_of: dict[int, _OpenChunk] = {}
        self._compressors: dict[int, Any] = {}
        self._stats: dict[str, BatchCounter] = {}
        self._windows = Windows()
        # metadata copies wait for the first message's time: a copy stamped 0 would stretch
        # the file's time span back to the clock's origin
        self._copies: list[bytes] = []
        if self._owns_file:
            try:
                self._file: IO[bytes] = open(os.fspath(path), "wb")  # type: ignore[arg-type]  # noqa: SIM115
            except OSError as exc:  # nothing recorded yet, so nothing to be readable
                raise SessionWriteError(
                    f"cannot create {self._name}: {exc.strerror or exc}") from exc
        else:
            assert not isinstance(path, str | os.PathLike)
            self._file = path
        try:
            self._out = McapOut(self._file)
            library = f"{schemas.LIBRARY_PREFIX}/{schemas.FORMAT_VERSION}"
            self._out.start(profile=schemas.PROFILE, library=library)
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
        """Add a metadata record (values are stored as strings) and its checked copy."""
        self._guard(self._add_metadata, name, {str(k): str(v) for k, v in data.items()})

    def add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        """Add an attachment (for example the protocol's full text)."""
        self._guard(self._add_attachment, name, media_type, bytes(data))

    def add_encoded(self, topic: str, log_time_ns: int, publish_time_ns: int, data: bytes,
                    sequence: int | None = None) -> None:
        """Write an already encoded message on a session topic (copying between files keeps
        the message's ``sequence``, so a hole in it stays visible)."""
        self._guard(self._add_encoded, topic, log_time_ns, publish_time_ns, bytes(data),
                    sequence)

    def flush(self) -> None:
        """Close the open chunks and put everything on disk (fsync) now."""
        self._guard(self._flush_chunk, True)

    def copy_trials_from(self, session: Session, trial_ids: Iterable[str]) -> CopyResult:
        """Copy kept trials of an earlier session (for ``--resume``).

        For each id, the last completed attempt is copied: every message between its prompt
        and its trial_end with its time and sequence number unchanged, except events: only
        the trial's own, numbered afresh (an event of the whole session that happens to share
        a trial's time, such as the first prompt's session_start, is not the trial's). The
        windows are recorded (metadata ``resume``), so the rests between them count as not
        copied, not as lost. The resumed run must stamp its own items after
        ``CopyResult.end_ns``.
        """
        wanted = set(trial_ids)
        records = {}
        for rec in session.trials():
            if rec.trial_id in wanted and rec.status == "completed":
                records[rec.trial_id] = rec
        spans = sorted((r.start_ns, r.end_ns, r.trial_id) for r in records.values())
        windows = [(a, b) for a, b, _t in spans]
        result = CopyResult(windows=windows, trial_ids=sorted(records))
        if not windows:
            return result
        self._windows = Windows(windows)
        inherited = [x for x in session.losses if any(x.overlaps(a, b) for a, b in windows)]
        self.add_metadata(schemas.RESUME_RECORD, {
            "from": session.path, "trials": ",".join(result.trial_ids),
            "windows_ns": self._windows.to_record(), "losses": losses_to_text(inherited)})
        starts = [w[0] for w in windows]

        def select(m: Message) -> tuple[bool, int | None]:
            i = bisect.bisect_right(starts, m.log_time) - 1
            if i < 0 or m.log_time > windows[i][1]:
                return False, None
            if m.topic != schemas.EVENTS_TOPIC:
                return True, m.sequence
            return json.loads(bytes(m.data)).get("trial_id") == spans[i][2], None

        self._guard(self._copy, session, select, result)
        return result

    def copy_all_from(self, session: Session) -> CopyResult:
        """Copy every message the reader can read from ``session`` (for ``recover``), with
        times and sequence numbers unchanged. Metadata is the caller's to copy."""
        result = CopyResult()
        self._windows = Windows.from_record(session.metadata.get(schemas.RESUME_RECORD))
        self._guard(self._copy, session, None, result)
        return result

    def close(self) -> None:
        """Finish the file (sensors record, summary and footer) and close it. Safe to call
        twice."""
        if self._closed:
            return
        if self._error is not None:
            self._closed = True
            self._close_quietly()
            return
        try:
            self._finalize_all()
            if self._copies:
                self._emit_copies(self._last_t_ns)
                self._finalize_all()
            sensors: dict[str, str] = {}
            for counter in self._stats.values():
                counter.flush(self._windows)
                sensors.update(counter.stats.to_record())
            if sensors:
                self._out.metadata(schemas.SENSORS_RECORD, sensors)
            self._out.finish()
            self._closed = True
            self._sync()
            if self._owns_file:
                self._file.close()
        except OSError as exc:
            self._closed = True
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
            self._safe_bytes = self._out.pos
            return
        self._last_fsync = now
        if self._fsync and hasattr(self._file, "fileno"):
            try:
                os.fsync(self._file.fileno())
            except (AttributeError, ValueError, OSError) as exc:
                if isinstance(exc, OSError) and exc.errno not in (errno.EINVAL, errno.EBADF):
                    raise
        self._safe_bytes = self._out.pos

    def _flush_chunk(self, force: bool = False) -> None:
        if self._copies:
            self._emit_copies(self._last_t_ns)
        if self._pending:
            self._finalize_all()
        self._sync(force=force)
        self._pending = False
        self._safe_t_ns = self._last_t_ns
        self._chunk_start_ns = None

    def _channel(self, topic: str) -> int:
        encoding, schema_name, meta = schemas.channel_spec(topic)
        schema_id = 0
        if schema_name is not None:
            schema_id = self._schema_ids.get(schema_name, 0)
            if not schema_id:
                body = json.dumps(schemas.JSON_SCHEMAS[schema_name]).encode()
                schema_id = self._out.schema(schema_name, "jsonschema", body)
                self._schema_ids[schema_name] = schema_id
        # Schema and channel records go between chunks, before every message of their
        # channel, so a reader finds them without decompressing chunks it does not need.
        cid = self._out.channel(topic, encoding, schema_id, meta)
        self._channels[topic] = cid
        key = schemas.chunk_group(topic)
        g = self._groups.get(key)
        if g is None:
            level = schemas.ZSTD_LEVELS.get(key, schemas.ZSTD_LEVEL)
            comp = self._compressors.get(level)
            if comp is None:
                comp = self._compressors[level] = zstandard.ZstdCompressor(level=level)
            placement = (topic[len(schemas.SAMPLES_PREFIX):]
                         if topic.startswith(schemas.SAMPLES_PREFIX) else None)
            g = self._groups[key] = _OpenChunk(comp, placement)
        self._group_of[cid] = g
        return cid

    def _add_encoded(self, topic: str, log_time: int, publish_time: int, data: bytes,
                     sequence: int | None = None) -> None:
        if self._copies:
            self._emit_copies(int(log_time))
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._channel(topic)
        if sequence is None:
            seq = self._seq.get(cid, 0)
            self._seq[cid] = seq + 1
        else:
            seq = int(sequence)
            self._seq[cid] = max(self._seq.get(cid, 0), seq + 1)
        log_time, publish_time = int(log_time), int(publish_time)
        # This runs ~600 times per second of session: a tuple append, records built per chunk.
        g = self._group_of[cid]
        if not g.messages:
            g.first_ns = log_time
        g.messages.append((cid, seq, log_time, publish_time, data))
        g.size += _MSG_OVERHEAD + len(data)
        if g.size > CHUNK_SIZE_BYTES:
            self._finalize_group(g)
        self._pending = True
        last = self._last_t_ns
        if log_time > last or publish_time > last:
            self._last_t_ns = last = max(log_time, publish_time)
        if self._chunk_start_ns is None:
            self._chunk_start_ns = log_time
        elif last - self._chunk_start_ns >= self._chunk_ns:
            self._flush_chunk()

    def _emit_copies(self, t_ns: int) -> None:
        copies, self._copies = self._copies, []
        for data in copies:
            self._add_encoded(schemas.METADATA_TOPIC, t_ns, t_ns, data)

    def _add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._out.metadata(name, data)
        self._copies.append(schemas.encode_metadata_copy(name, data))
        self._sync()

    def _add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        self._out.attachment(name, media_type, data, self._last_t_ns)
        self._sync()

    def _copy(self, session: Session,
              select: Callable[[Message], tuple[bool, int | None]] | None,
              result: CopyResult) -> None:
        """Copy the messages ``select`` keeps (all but the metadata copies, if None), with
        the sequence number it gives (None: numbered afresh)."""
        counts = result.messages
        for m in session.messages():
            if m.topic == schemas.METADATA_TOPIC:
                continue
            keep, seq = (True, m.sequence) if select is None else select(m)
            if not keep:
                continue
            self._add_encoded(m.topic, m.log_time, m.publish_time, bytes(m.data), seq)
            counts[m.topic] = counts.get(m.topic, 0) + 1
            result.start_ns = (m.log_time if result.start_ns is None
                               else min(result.start_ns, m.log_time))
            result.end_ns = max(result.end_ns, m.log_time, m.publish_time)
        self._flush_chunk(True)

    def _finalize_all(self) -> None:
        """Close every open chunk, the one with the earliest message first."""
        for g in sorted(self._groups.values(), key=lambda g: g.first_ns):
            self._finalize_group(g)

    def _finalize_group(self, g: _OpenChunk) -> None:
        if not g.messages:
            return
        cid_t, seq_t, log_t, pub_t, datas = zip(*g.messages, strict=True)
        g.messages, g.size = [], 0
        self._out.chunk(cid_t, seq_t, log_t, pub_t, datas, g.compressor)
        if g.placement is not None:  # the batches of one placement, counted as the reader does
            counter = self._stats.get(g.placement)
            if counter is None:
                counter = self._stats[g.placement] = BatchCounter(g.placement)
            for seq, log, pub, data in zip(seq_t, log_t, pub_t, datas, strict=True):
                counter.add(seq, log, pub, data)
            if counter.due():
                counter.flush(self._windows)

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
