"""Reading session files, complete or cut short.

The reader walks the file's records in order (as mcap's ``NonSeekingReader`` does) instead of
trusting the summary at the end, because a crashed recording has no summary: it keeps every
complete, CRC-valid chunk and stops at the first incomplete or damaged record, setting
``truncated``. The message index records after each chunk say where its messages are, so
no Python runs per message: raw/preview chunks are not even decompressed when the file is
opened, ``samples(p)`` decompresses only the chunks of ``p`` and copies each chunk's batches
with one join per array into arrays preallocated from the first pass (docs/session-format.md,
"Chunks"). A chunk without its indexes (a cut file) is walked record by record.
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
_OP_MESSAGE_INDEX, _OP_ATTACHMENT, _OP_METADATA = 7, 9, 12
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")
_SB_HEAD_SIZE = 20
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
    #: Every message of the chunk in record order: channel ids and offsets of the message
    #: records in the decompressed chunk (from the message indexes, or a walk of the records).
    cids: np.ndarray[Any, np.dtype[np.uint16]] = field(
        default_factory=lambda: np.empty(0, np.uint16))
    offsets: np.ndarray[Any, np.dtype[np.int64]] = field(
        default_factory=lambda: np.empty(0, np.int64))
    channels: frozenset[int] = frozenset()
    verified: bool = False  #: decompressed and CRC-checked by the scan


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
        """Every decoded sample of ``placement``, in file order, as contiguous arrays.

        Only chunks holding batches of this placement are decompressed, and each chunk's
        batches are copied with one join per array, not one numpy call per batch.
        """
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
        with open(self.path, "rb") as f:
            for chunk in self._chunks:
                if chunk.channels.isdisjoint(wanted):
                    continue
                # In a version-2 file the chunk holds only this placement's batches.
                sel = (np.arange(chunk.cids.size) if chunk.channels <= wanted
                       else np.flatnonzero(np.isin(chunk.cids, list(wanted))))
                data = self._chunk_data(f, chunk)
                raw = np.frombuffer(data, dtype=np.uint8)
                body = chunk.offsets[sel] + 31
                n = _gather(raw, body + 12, "<u4").astype(np.int64)
                got = int(n.sum())
                if pos + got > total:  # only if the file changed under us
                    break
                first = _gather(raw, body + 4, "<i8")
                names_len = _gather(raw, body + 18, "<u2").astype(np.int64)
                ncols = _gather(raw, body + 16, "<u2").astype(np.int64)
                t_at = (body + _SB_HEAD_SIZE + names_len).tolist()
                counts = n.tolist()
                mv = memoryview(data)
                # Copy each batch's arrays by slicing: one join per array and chunk (batches
                # of one placement sit back to back), no per-element gather.
                t = np.frombuffer(
                    b"".join([mv[a : a + 8 * m] for a, m in zip(t_at, counts, strict=True)]),
                    dtype="<i8")
                delta = _gather(raw, body, "<u4") == _SB_V2_U32
                if delta.any():
                    # Version 2: differences, each batch's first one absolute. A cumulative
                    # sum over the chunk minus its value before each batch rebuilds them.
                    c = np.cumsum(np.where(np.repeat(delta, n), t, 0), dtype=np.int64)
                    before = np.concatenate([[0], c[np.cumsum(n)[:-1] - 1]])
                    t = np.where(np.repeat(delta, n), c - np.repeat(before, n), t)
                t_ns[pos : pos + got] = t
                index[pos : pos + got] = (np.repeat(first - (np.cumsum(n) - n), n)
                                          + np.arange(got))
                uniform = bool((names_len == names_len[0]).all()
                               and (ncols == len(names)).all())
                if uniform and n.size > 1:  # the same column names in every batch
                    fields = raw[(body + _SB_HEAD_SIZE)[:, None] + np.arange(names_len[0])]
                    uniform = bool((fields == fields[0]).all())
                batch_names = (schemas.samples_header(data, int(body[0]))[2]
                               if uniform else ())
                if uniform and batch_names == names:
                    for j in range(len(names)):
                        block[j, pos : pos + got] = np.frombuffer(b"".join(
                            [mv[a + (8 + 4 * j) * m : a + (12 + 4 * j) * m]
                             for a, m in zip(t_at, counts, strict=True)]), dtype="<f4")
                else:  # mixed column sets: one batch at a time
                    p = pos
                    for b in range(n.size):
                        _f, t, bn, values = schemas.decode_samples(data, int(body[b]))
                        for j, name in enumerate(bn):
                            block[col[name], p : p + t.shape[0]] = values[j]
                        p += t.shape[0]
                mv.release()
                pos += got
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
        # A chunk is processed once the record after its message indexes is complete, so that
        # a cut in the middle of the indexes falls back to walking the chunk's records.
        pending: tuple[_Chunk, mmap.mmap] | None = None
        indexes: list[tuple[int, np.ndarray[Any, Any]]] = []
        try:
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
                    if opcode == _OP_MESSAGE_INDEX and pending is not None:
                        cid, rlen = struct.unpack_from("<HI", body, 0)
                        pairs = np.frombuffer(body, dtype="<u8", count=rlen // 8, offset=6)
                        indexes.append((cid, pairs.reshape(-1, 2).copy()))
                        pos = body_at + length
                        continue
                    if pending is not None:
                        self._index_chunk(*pending, indexes)
                        self._chunks.append(pending[0])
                        pending, indexes = None, []
                    if not seen_header:
                        if opcode != _OP_HEADER:
                            raise SessionFileError(
                                f"{self.path} is a damaged MCAP file (no header)")
                        self._check_header(_parse(Header, body))
                        seen_header = True
                    elif opcode == _OP_CHUNK:
                        pending = (_Chunk(body_at, length), mm)
                    elif opcode == _OP_CHANNEL:  # version 2 writes them between chunks
                        ch = _parse(Channel, body)
                        self._topics[ch.id] = ch.topic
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
                    pending = None
                    self._fail(f"damaged record at byte {pos}: {exc}")
                    break
                finally:
                    body.release()
                pos = body_at + length
            if pending is not None:  # the file ends inside or right after this chunk's indexes
                self._index_chunk(pending[0], pending[1], None)
                self._chunks.append(pending[0])
        except SessionFileError:
            raise
        except Exception as exc:
            self._fail(f"damaged chunk before byte {pos}: {exc}")

    def _check_header(self, header: Any) -> None:
        self.library = str(header.library)
        if not self.library.startswith(schemas.LIBRARY_PREFIX):
            writer = self.library or "an unknown program"
            raise SessionFileError(
                f"{self.path} is an MCAP file written by {writer}, not a wbv-lab session file"
            )

    def _decompress(self, body: memoryview, *, check: bool = True) -> bytes:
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
        if len(data) != usize or (check and crc and zlib.crc32(data) != crc):
            raise ValueError("chunk CRC mismatch")
        return data

    def _index_chunk(
        self, chunk: _Chunk, mm: mmap.mmap,
        indexes: list[tuple[int, np.ndarray[Any, Any]]] | None,
    ) -> None:
        """Find the chunk's messages, then read its events and health and count its batches.

        With the message indexes that follow the chunk this costs a few numpy calls per
        chunk, and a chunk of raw bytes and preview only (format version 2) is not even
        decompressed; without indexes (a cut file) the chunk's records are walked one by one.
        """
        lazy = bool(indexes) and all(
            self._topics.get(c, "").startswith((schemas.RAW_PREFIX, schemas.PREVIEW_PREFIX))
            for c, _p in indexes or ())
        if lazy and indexes:
            start, end = struct.unpack_from("<QQ", mm, chunk.offset)
            cids = np.concatenate([np.full(len(p), c, dtype=np.uint16) for c, p in indexes])
            offs = np.concatenate([p[:, 1] for _c, p in indexes]).astype(np.int64)
            order = np.argsort(offs, kind="stable")
            chunk.cids, chunk.offsets = cids[order], offs[order]
            chunk.channels = frozenset(c for c, _p in indexes)
            self.start_ns = start if self.start_ns is None else min(self.start_ns, start)
            self.end_ns = end if self.end_ns is None else max(self.end_ns, end)
            return
        with memoryview(mm)[chunk.offset : chunk.offset + chunk.length] as body:
            data = self._decompress(body)
        chunk.verified = True
        cids, offsets = self._walk(data) if not indexes else self._from_indexes(data, indexes)
        chunk.cids, chunk.offsets = cids, offsets
        chunk.channels = frozenset(np.unique(cids).tolist())
        if offsets.size == 0:
            return
        raw = np.frombuffer(data, dtype=np.uint8)
        log_t = _gather(raw, offsets + 15, "<u8").astype(np.int64)
        pub_t = _gather(raw, offsets + 23, "<u8").astype(np.int64)
        lo, hi = int(log_t.min()), int(max(log_t.max(), pub_t.max()))
        self.start_ns = lo if self.start_ns is None else min(self.start_ns, lo)
        self.end_ns = hi if self.end_ns is None else max(self.end_ns, hi)
        ends = offsets + 9 + _gather(raw, offsets + 1, "<u8").astype(np.int64)
        for cid in np.unique(cids).tolist():
            topic = self._topics.get(cid)
            sel = np.flatnonzero(cids == cid)
            if topic is None:
                raise ValueError(f"message on unknown channel {cid}")
            if topic.startswith(schemas.SAMPLES_PREFIX):
                self._count_batches(topic[len(schemas.SAMPLES_PREFIX):], raw, offsets[sel],
                                    log_t[sel], pub_t[sel])
            elif topic in (schemas.EVENTS_TOPIC, schemas.HEALTH_TOPIC):
                decode = (schemas.decode_event if topic == schemas.EVENTS_TOPIC
                          else schemas.decode_health)
                out: list[Any] = self.events if topic == schemas.EVENTS_TOPIC else self.health
                for start, end in zip((offsets[sel] + 31).tolist(), ends[sel].tolist(),
                                      strict=True):
                    out.append(decode(data[start:end]))

    def _walk(self, data: bytes) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
        """Channel ids and offsets of the messages of a chunk, walking its records."""
        cids: list[int] = []
        offs: list[int] = []
        pos, size = 0, len(data)
        while pos + _REC.size <= size:
            opcode, length = _REC.unpack_from(data, pos)
            body = pos + _REC.size
            if body + length > size:
                raise ValueError("record runs past the end of its chunk")
            if opcode == _OP_MESSAGE:
                cids.append(_MSG.unpack_from(data, body)[0])
                offs.append(pos)
            elif opcode == _OP_CHANNEL:
                ch = _parse(Channel, data[body : body + length])
                self._topics[ch.id] = ch.topic
            pos = body + length
        return np.array(cids, dtype=np.uint16), np.array(offs, dtype=np.int64)

    def _from_indexes(
        self, data: bytes, indexes: list[tuple[int, np.ndarray[Any, Any]]]
    ) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
        """Channel ids and offsets of a chunk's messages in record order, from its indexes."""
        cids = np.concatenate([np.full(len(p), c, dtype=np.uint16) for c, p in indexes])
        offs = np.concatenate([p[:, 1] for _c, p in indexes]).astype(np.int64)
        order = np.argsort(offs, kind="stable")
        cids, offs = cids[order], offs[order]
        # Channel records sit in the chunk before the first message of their channel.
        first = int(offs[0]) if offs.size else len(data)
        if first or any(c not in self._topics for c in np.unique(cids).tolist()):
            pos = 0
            while pos < len(data):
                opcode, length = _REC.unpack_from(data, pos)
                body = pos + _REC.size
                if opcode == _OP_CHANNEL:
                    ch = _parse(Channel, data[body : body + length])
                    self._topics[ch.id] = ch.topic
                    pos = body + length
                elif opcode == _OP_MESSAGE:
                    # Skip ahead to the next record that is not an indexed message.
                    nxt = np.searchsorted(offs, pos, side="right")
                    pos = body + length
                    while nxt < offs.size and offs[nxt] == pos:
                        (ln,) = struct.unpack_from("<Q", data, pos + 1)
                        pos += _REC.size + ln
                        nxt += 1
                else:
                    pos = body + length
        if offs.size and (int(offs[-1]) + 31 > len(data) or data[int(offs[0])] != _OP_MESSAGE):
            raise ValueError("message index does not match its chunk")
        return cids, offs

    def _count_batches(self, placement: str, raw: np.ndarray[Any, Any],
                       offsets: np.ndarray[Any, Any], first_t: np.ndarray[Any, Any],
                       last_t: np.ndarray[Any, Any]) -> None:
        st = self.sensor_stats.get(placement)
        if st is None:
            st = self.sensor_stats[placement] = SensorStats(placement)
        body = offsets + 31
        magic = _gather(raw, body, "<u4")
        if not ((magic == _SB_MAGICS_U32[0]) | (magic == _SB_MAGICS_U32[-1])).all():
            raise ValueError("not a sample batch message")
        first_index = _gather(raw, body + 4, "<i8")
        n = _gather(raw, body + 12, "<u4").astype(np.int64)
        names_len = _gather(raw, body + 18, "<u2")
        if (names_len == names_len[0]).all():
            fields = raw[(body + _SB_HEAD_SIZE)[:, None] + np.arange(int(names_len[0]))]
            # nearly always one column set per chunk: a comparison, not a sort, tells
            distinct = ([0] if bool((fields == fields[0]).all()) else
                        sorted(np.unique(fields, axis=0, return_index=True)[1].tolist()))
        else:  # rare: column sets of different widths, look at every batch
            distinct = list(range(body.size))
        for j in distinct:
            _f, _n, names, _ = schemas.samples_header(raw.data, int(body[j]))
            if names != st.column_names:
                st.column_names = st.column_names + tuple(
                    c for c in names if c not in st.column_names)
        # Lost samples: gaps between one batch's end and the next one's first index.
        prev_end = np.maximum.accumulate(first_index + n)
        expected = np.empty_like(first_index)
        expected[0] = st.samples_end if st.batches else first_index[0]
        expected[1:] = prev_end[:-1]
        if st.batches:
            expected[1:] = np.maximum(expected[1:], st.samples_end)
        st.lost_samples += int(np.clip(first_index - expected, 0, None).sum())
        st.samples_end = max(int(expected.max()), int(prev_end[-1]))
        st.batches += int(n.size)
        st.samples += int(n.sum())
        if st.first_t_ns is None:
            st.first_t_ns = int(first_t[0])
        lt = int(last_t.max())
        st.last_t_ns = lt if st.last_t_ns is None else max(st.last_t_ns, lt)

    def _chunk_data(self, f: Any, chunk: _Chunk) -> bytes:
        f.seek(chunk.offset)
        # The scan checked the CRC of every chunk it decompressed.
        return self._decompress(memoryview(f.read(chunk.length)), check=not chunk.verified)

    def _messages(
        self, wanted: set[int] | None
    ) -> Iterator[tuple[int, int, int, bytes, int, int]]:
        with open(self.path, "rb") as f:
            for chunk in self._chunks:
                if wanted is not None and chunk.channels.isdisjoint(wanted):
                    continue
                sel = (np.arange(chunk.cids.size) if wanted is None or chunk.channels <= wanted
                       else np.flatnonzero(np.isin(chunk.cids, list(wanted))))
                try:
                    data = self._chunk_data(f, chunk)
                except (ValueError, zstandard.ZstdError) as exc:
                    # A damaged chunk the scan did not decompress: keep what came before it.
                    self._fail(f"damaged chunk at byte {chunk.offset}: {exc}")
                    return
                for cid, off in zip(chunk.cids[sel].tolist(), chunk.offsets[sel].tolist(),
                                    strict=True):
                    length, _c, _seq, log_time, publish_time = _MSG_AT.unpack_from(data, off + 1)
                    yield cid, log_time, publish_time, data, off + 31, off + 9 + length


_MSG_AT = struct.Struct("<QHIQQ")
_SB_MAGICS_U32 = [int.from_bytes(m, "little") for m in schemas.SB_MAGICS]
_SB_V2_U32 = _SB_MAGICS_U32[0]


def _gather(raw: np.ndarray[Any, Any], at: np.ndarray[Any, Any], dtype: str) -> Any:
    """Values of ``dtype`` at the (unaligned) byte offsets ``at`` of a uint8 buffer."""
    width = np.dtype(dtype).itemsize
    idx = np.asarray(at, dtype=np.int64)[:, None] + np.arange(width)
    return raw[idx].copy().view(dtype).reshape(-1)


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
