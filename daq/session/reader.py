"""Reading session files, complete or cut short.

The reader walks the file's records in order (as mcap's ``NonSeekingReader`` does) instead of
trusting the summary at the end, because a crashed recording has no summary: it keeps every
complete, CRC-valid chunk and stops at the first incomplete or damaged record, setting
``truncated``. Sample batches are decoded with one ``np.frombuffer`` per array into arrays
preallocated from the first pass, so a 3 h session reads in seconds.
"""

from __future__ import annotations

import io
import mmap
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Channel, Header, Metadata

from daq.session import schemas
from daq.stream import Event, Health, RawChunk

_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 4, 5, 6
_OP_ATTACHMENT, _OP_METADATA = 9, 12
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")
# A record longer than this is garbage from a damaged file, not a real record.
_MAX_RECORD = 1 << 31


class SessionFileError(Exception):
    """The file is not a readable session file; the message says why."""


@dataclass
class SampleTable:
    """Samples of one sensor: per-sample times (ns), sample indices and float32 columns."""

    t_ns: np.ndarray[Any, np.dtype[np.int64]]
    columns: dict[str, np.ndarray[Any, np.dtype[np.float32]]]
    index: np.ndarray[Any, np.dtype[np.int64]] = field(
        default_factory=lambda: np.empty(0, dtype=np.int64)
    )

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def to_pandas(self) -> pd.DataFrame:
        """Table with ``t_ns``, ``index`` and one column per channel (units: SAMPLE_UNITS)."""
        data: dict[str, Any] = {"t_ns": self.t_ns}
        if len(self.index) == len(self.t_ns):
            data["index"] = self.index
        data.update(self.columns)
        return pd.DataFrame(data)


@dataclass
class TrialRecord:
    """One attempt at one trial, rebuilt from the trial events (times in session ns)."""

    trial_id: str
    posture: str | None
    frequency_hz: float | None
    repeat: int | None
    status: str  #: completed | skipped | aborted | invalid
    reason: str
    start_ns: int
    end_ns: int
    hold_start_ns: int | None = None
    hold_end_ns: int | None = None
    attempt: int = 1  #: 1 for the first attempt of this trial id, 2 for its first redo, ...
    extra: dict[str, Any] = field(default_factory=dict)  #: the prompt's and trial_end's extra


@dataclass
class SensorStats:
    """What the sample batches of one placement say, from the first pass (no decoding)."""

    placement: str
    batches: int = 0
    samples: int = 0
    lost_samples: int = 0  #: gaps in the sample index between consecutive batches
    first_t_ns: int | None = None
    last_t_ns: int | None = None
    column_names: tuple[str, ...] = ()
    samples_end: int = 0  #: one past the highest sample index seen

    @property
    def delivered_hz(self) -> float:
        """Mean recorded sample rate, Hz."""
        if self.first_t_ns is None or self.last_t_ns is None or self.samples < 2:
            return 0.0
        span = self.last_t_ns - self.first_t_ns
        return (self.samples - 1) / (span / 1e9) if span > 0 else 0.0


@dataclass
class _Chunk:
    offset: int  #: offset of the chunk record's body in the file
    length: int


def _parse(cls: Any, body: bytes | memoryview) -> Any:
    return cls.read(ReadDataStream(io.BytesIO(bytes(body))))


class Session:
    """A session file opened for reading; see :func:`open_session`."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = os.fspath(path)
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.attachment_media_types: dict[str, str] = {}
        self.events: list[Event] = []
        self.health: list[Health] = []
        self.truncated = False
        self.damage = ""  #: why reading stopped early, in words ("" for a complete file)
        self.library = ""
        self.sensor_stats: dict[str, SensorStats] = {}
        self.start_ns: int | None = None  #: earliest message time
        self.end_ns: int | None = None  #: latest message time
        self._topics: dict[int, str] = {}
        self._chunks: list[_Chunk] = []
        self._zstd = zstandard.ZstdDecompressor()
        self._scan()

    # -- public API ---------------------------------------------------------------------------

    @property
    def placements(self) -> list[str]:
        """Placements with samples or raw data in the file."""
        found = set(self.sensor_stats)
        for topic in self._topics.values():
            if topic.startswith(schemas.RAW_PREFIX):
                found.add(topic[len(schemas.RAW_PREFIX) :])
        order = {"forehead": 0, "backhead": 1, "seat": 2, "plate": 3}
        return sorted(found, key=lambda p: (order.get(p, 99), p))

    @property
    def duration_s(self) -> float:
        """Time from the first to the last message, s."""
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def samples(self, placement: str) -> SampleTable:
        """Every decoded sample of ``placement``, in file order, as contiguous arrays."""
        stats = self.sensor_stats.get(placement)
        if stats is None:
            return SampleTable(np.empty(0, np.int64), {}, np.empty(0, np.int64))
        names = stats.column_names
        total = stats.samples
        t_ns = np.empty(total, dtype=np.int64)
        index = np.empty(total, dtype=np.int64)
        block = np.full((len(names), total), np.nan, dtype=np.float32)
        col = {name: i for i, name in enumerate(names)}
        pos = 0
        wanted = self._ids(schemas.SAMPLES_PREFIX + placement)
        for _cid, _lt, _pt, buf, start, _end in self._messages(wanted):
            first, t, batch_names, values = schemas.decode_samples(buf, start)
            n = t.shape[0]
            if pos + n > total:  # only if the file changed under us
                break
            t_ns[pos : pos + n] = t
            index[pos : pos + n] = np.arange(first, first + n)
            if batch_names == names:
                block[:, pos : pos + n] = values
            else:
                for j, name in enumerate(batch_names):
                    block[col[name], pos : pos + n] = values[j]
            pos += n
        return SampleTable(t_ns[:pos], {name: block[i, :pos] for name, i in col.items()},
                           index[:pos])

    def raw(self, placement: str) -> Iterator[RawChunk]:
        """The raw bytes of ``placement`` as received, with host receive times."""
        wanted = self._ids(schemas.RAW_PREFIX + placement)
        for _cid, log_time, _pt, buf, start, end in self._messages(wanted):
            yield RawChunk(placement, log_time, bytes(buf[start:end]))

    def iter_encoded(self) -> Iterator[tuple[str, int, int, memoryview]]:
        """Every message in file order as (topic, log_time ns, publish_time ns, data)."""
        for cid, log_time, publish_time, buf, start, end in self._messages(None):
            yield self._topics[cid], log_time, publish_time, memoryview(buf)[start:end]

    def trials(self) -> list[TrialRecord]:
        """Trial attempts rebuilt from the events ("Trial events" in docs/contracts.md)."""
        return build_trials(self.events, truncated=self.truncated)

    # -- internals ----------------------------------------------------------------------------

    def _ids(self, topic: str) -> set[int]:
        return {cid for cid, t in self._topics.items() if t == topic}

    def _fail(self, why: str) -> None:
        self.truncated = True
        if not self.damage:
            self.damage = why

    def _scan(self) -> None:
        try:
            with open(self.path, "rb") as f:
                size = os.fstat(f.fileno()).st_size
                if size < len(_MAGIC):
                    raise SessionFileError(f"{self.path} is too short to be a session file")
                with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                    self._scan_buffer(mm, size)
        except OSError as exc:
            raise SessionFileError(f"cannot read {self.path}: {exc.strerror or exc}") from exc

    def _scan_buffer(self, mm: mmap.mmap, size: int) -> None:
        if mm[: len(_MAGIC)] != _MAGIC:
            raise SessionFileError(f"{self.path} is not an MCAP file, so not a session file")
        pos = len(_MAGIC)
        seen_header = False
        while True:
            if pos + _REC.size > size:
                self._fail("file ends in the middle of a record")
                break
            opcode, length = _REC.unpack_from(mm, pos)
            body_at = pos + _REC.size
            if length > _MAX_RECORD or body_at + length > size:
                self._fail("file ends in the middle of a record")
                break
            body = memoryview(mm)[body_at : body_at + length]
            try:
                if not seen_header:
                    if opcode != _OP_HEADER:
                        raise SessionFileError(f"{self.path} is a damaged MCAP file (no header)")
                    self._check_header(_parse(Header, body))
                    seen_header = True
                elif opcode == _OP_CHUNK:
                    chunk = _Chunk(body_at, length)
                    self._scan_chunk(self._decompress(body))
                    self._chunks.append(chunk)
                elif opcode == _OP_METADATA:
                    rec = _parse(Metadata, body)
                    self.metadata[rec.name] = dict(rec.metadata)
                elif opcode == _OP_ATTACHMENT:
                    rec = _parse(Attachment, body)
                    self.attachments[rec.name] = bytes(rec.data)
                    self.attachment_media_types[rec.name] = str(rec.media_type)
                elif opcode == _OP_FOOTER:
                    end = body_at + length
                    if mm[end : end + len(_MAGIC)] != _MAGIC:
                        self._fail("the closing magic bytes are missing")
                    break
            except SessionFileError:
                raise
            except Exception as exc:  # damaged bytes: keep what was read before them
                self._fail(f"damaged record at byte {pos}: {exc}")
                break
            finally:
                body.release()
            pos = body_at + length

    def _check_header(self, header: Any) -> None:
        self.library = str(header.library)
        if not self.library.startswith(schemas.LIBRARY_PREFIX):
            writer = self.library or "an unknown program"
            raise SessionFileError(
                f"{self.path} is an MCAP file written by {writer}, not a wbv-lab session file"
            )

    def _decompress(self, body: memoryview) -> bytes:
        _s, _e, usize, crc, clen = _CHUNK_HEAD.unpack_from(body, 0)
        compression = bytes(body[_CHUNK_HEAD.size : _CHUNK_HEAD.size + clen]).decode()
        at = _CHUNK_HEAD.size + clen
        (rlen,) = struct.unpack_from("<Q", body, at)
        records = body[at + 8 : at + 8 + rlen]
        if compression == "zstd":
            data = self._zstd.decompress(records, max_output_size=usize)
        elif compression == "":
            data = bytes(records)
        else:
            raise ValueError(f"unsupported chunk compression {compression!r}")
        if len(data) != usize or (crc and zlib.crc32(data) != crc):
            raise ValueError("chunk CRC mismatch")
        return data

    def _scan_chunk(self, data: bytes) -> None:
        pos, size = 0, len(data)
        samples_ids = {c for c, t in self._topics.items() if t.startswith(schemas.SAMPLES_PREFIX)}
        while pos < size:
            opcode, length = _REC.unpack_from(data, pos)
            body = pos + _REC.size
            if opcode == _OP_MESSAGE:
                cid, _seq, log_time, publish_time = _MSG.unpack_from(data, body)
                start, end = body + _MSG.size, body + length
                if self.start_ns is None or log_time < self.start_ns:
                    self.start_ns = log_time
                if self.end_ns is None or publish_time > self.end_ns:
                    self.end_ns = max(publish_time, log_time)
                if cid in samples_ids:
                    self._count_batch(cid, data, start, log_time, publish_time)
                else:
                    topic = self._topics.get(cid)
                    if topic == schemas.EVENTS_TOPIC:
                        self.events.append(schemas.decode_event(data[start:end]))
                    elif topic == schemas.HEALTH_TOPIC:
                        self.health.append(schemas.decode_health(data[start:end]))
                    elif topic is None:
                        raise ValueError(f"message on unknown channel {cid}")
            elif opcode == _OP_CHANNEL:
                ch = _parse(Channel, data[body : body + length])
                self._topics[ch.id] = ch.topic
                if ch.topic.startswith(schemas.SAMPLES_PREFIX):
                    samples_ids.add(ch.id)
            pos = body + length

    def _count_batch(self, cid: int, data: bytes, start: int, first_t: int, last_t: int) -> None:
        placement = self._topics[cid][len(schemas.SAMPLES_PREFIX) :]
        st = self.sensor_stats.get(placement)
        if st is None:
            st = self.sensor_stats[placement] = SensorStats(placement)
        first_index, n, names, _ = schemas.samples_header(data, start)
        expected = st.samples_end if st.batches else first_index
        if first_index > expected:
            st.lost_samples += first_index - expected
        st.samples_end = max(expected, first_index + n)
        st.batches += 1
        st.samples += n
        if names != st.column_names:
            st.column_names = st.column_names + tuple(c for c in names if c not in st.column_names)
        if st.first_t_ns is None:
            st.first_t_ns = first_t
        st.last_t_ns = last_t if st.last_t_ns is None else max(st.last_t_ns, last_t)

    def _messages(
        self, wanted: set[int] | None
    ) -> Iterator[tuple[int, int, int, bytes, int, int]]:
        with open(self.path, "rb") as f:
            for chunk in self._chunks:
                f.seek(chunk.offset)
                data = self._decompress(memoryview(f.read(chunk.length)))
                pos, size = 0, len(data)
                while pos < size:
                    opcode, length = _REC.unpack_from(data, pos)
                    body = pos + _REC.size
                    if opcode == _OP_MESSAGE:
                        cid, _seq, log_time, publish_time = _MSG.unpack_from(data, body)
                        if wanted is None or cid in wanted:
                            yield cid, log_time, publish_time, data, body + _MSG.size, body + length
                    pos = body + length


def build_trials(events: list[Event], *, truncated: bool = False) -> list[TrialRecord]:
    """Rebuild trial attempts from events: one record per prompt (or lone trial_end).

    An attempt without a trial_end is ``aborted``: "file truncated" if the file was cut,
    otherwise "no trial_end recorded". A redo is a separate record with ``attempt`` > 1.
    """
    done: list[TrialRecord] = []
    open_: dict[str, TrialRecord] = {}
    attempts: dict[str, int] = {}

    def start(ev: Event, tid: str) -> TrialRecord:
        attempts[tid] = attempts.get(tid, 0) + 1
        return TrialRecord(tid, ev.posture, ev.frequency_hz, ev.repeat, "aborted", "",
                           ev.t_ns, ev.t_ns, attempt=attempts[tid], extra=dict(ev.extra))

    def close(rec: TrialRecord, status: str, reason: str) -> None:
        rec.status, rec.reason = status, reason
        done.append(rec)

    for ev in events:
        tid = ev.trial_id
        if tid is None:
            continue
        if ev.kind == "prompt":
            if tid in open_:
                close(open_.pop(tid), "aborted", "prompted again before its trial_end")
            open_[tid] = start(ev, tid)
            continue
        rec = open_.get(tid)
        if rec is None:
            if ev.kind != "trial_end":
                continue
            rec = start(ev, tid)
        rec.end_ns = max(rec.end_ns, ev.t_ns)
        if ev.kind == "hold_start":
            rec.hold_start_ns = ev.t_ns
        elif ev.kind == "hold_end":
            rec.hold_end_ns = ev.t_ns
        elif ev.kind == "trial_end":
            open_.pop(tid, None)
            rec.extra.update(ev.extra)
            close(rec, ev.outcome or "completed", ev.message)
    why = "file truncated" if truncated else "no trial_end recorded"
    for rec in open_.values():
        close(rec, "aborted", why)
    done.sort(key=lambda r: (r.start_ns, r.attempt))
    return done


def open_session(path: str | os.PathLike[str]) -> Session:
    """Open a session file (complete or truncated); raises SessionFileError if it is not one."""
    return Session(path)
