"""Reading session files: complete, cut short, or damaged.

A file is opened through its indexes when every CRC checks, else scanned record by record
(``daq.session.scan``): a damaged chunk or record costs that part, never the rest. What was
lost is reported exactly: the damaged byte ranges (``damages``), per topic the messages and
time spans missing (``losses``, found from the messages' sequence numbers), and the trials
they touch (``trials()`` marks a trial ``invalid`` when its steady window lost samples or
its events were lost; every other trial keeps the numbers of the undamaged file).

Metadata records have no CRC: each one's copy in a CRC-checked chunk (``/metadata``) is used
when the file is not verified whole, and a record that disagrees with it is reported.
``samples(p)`` decompresses only the chunks of ``p`` and copies each chunk's batches with one
join per array into arrays preallocated from the counts (docs/session-format.md).
"""

from __future__ import annotations

import mmap
import os
from collections.abc import Iterable, Iterator
from typing import Any, NamedTuple

import numpy as np
import zstandard

from daq.events import TrialRecord, build_trials
from daq.session import schemas
from daq.session.contents import Chunk, Contents, Damage, NotASessionError, SampleRun
from daq.session.counts import (
    Loss,
    SensorStats,
    Windows,
    batch_heads,
    count_batches,
    join_heads,
    losses_from_text,
)
from daq.session.losses import mark_losses, merged_damages
from daq.session.records import (
    MSG_DTYPE,
    REC,
    ChunkTable,
    RecordError,
    decompress_chunk,
    gather,
    parse_chunk_head,
    read_message_index,
    walk_records,
)
from daq.session.samples import GROUP_BYTES, SampleTable, sample_table
from daq.session.scan import end_losses, losses, read_file
from daq.stream import Event, Health, RawChunk

__all__ = ["Damage", "Loss", "Message", "SampleTable", "SensorStats", "Session",
           "SessionFileError", "TrialRecord", "build_trials", "open_session"]


_SB_HEAD_SIZE = 20


_SB_DTYPE = np.dtype([("magic", "<u4"), ("first", "<i8"), ("n", "<u4"), ("ncols", "<u2"),
                      ("names_len", "<u2")])  # packed: the 20-byte batch header


_SB_V2_U32 = int.from_bytes(schemas.SB_MAGICS[0], "little")


class SessionFileError(Exception):
    """The file is not a readable session file; the message says why."""


class Message(NamedTuple):
    """One message as stored: topic, sequence number, times (ns) and encoded data."""

    topic: str
    sequence: int
    log_time: int
    publish_time: int
    data: memoryview


class Session:
    """A session file opened for reading; see :func:`open_session`."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = os.fspath(path)
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.attachment_media_types: dict[str, str] = {}
        self.events: list[Event] = []
        self.truncated = False  #: the file ends before its footer (a crash, a full disk)
        self.damages: list[Damage] = []  #: parts of the file that could not be used
        self.losses: list[Loss] = []  #: per topic, messages those parts held
        self.notes: list[str] = []  #: how the file was read and checked, in words
        self.indexed = False  #: opened through its indexes (every CRC checked)
        self.library = ""
        self.sensor_stats: dict[str, SensorStats] = {}
        self.start_ns: int | None = None  #: earliest message time
        self.end_ns: int | None = None  #: latest message time
        self._topics: dict[int, str] = {}
        self._chunk_list: list[Chunk] = []
        self._table: ChunkTable | None = None
        self._health_raw: list[tuple[bytes, list[tuple[int, int]]]] = []
        self._health: list[Health] | None = None
        self._zstd = zstandard.ZstdDecompressor()
        self._open()

    # -- public API ---------------------------------------------------------------------------

    @property
    def damaged(self) -> bool:
        """Whether any part of the file could not be used."""
        return bool(self.damages)

    def damaged_parts(self, t0_ns: int = 0, most: int = 3) -> str:
        """The damaged parts in one line: the first ``most`` (times in s since ``t0_ns``),
        then how many more ("" when there is none)."""
        parts = [d.describe(t0_ns) for d in self.damages[:most]]
        if len(self.damages) > most:
            parts.append(f"and {len(self.damages) - most} more damaged parts")
        return "; ".join(parts)

    @property
    def damage(self) -> str:
        """What is wrong with the file, in one line ("" for a complete, intact file)."""
        parts = [self.damaged_parts()] if self.damages else []
        if self.truncated:
            parts.append(next((n for n in self.notes if n.startswith("cut short")),
                              "cut short"))
        return "; ".join(parts)

    @property
    def health(self) -> list[Health]:
        """Every health record, in file order (decoded on first use)."""
        if self._health is None:
            self._health = [schemas.decode_health(data[a:b])
                            for data, spans in self._health_raw for a, b in spans]
        return self._health

    def last_health(self) -> dict[str, Health]:
        """The last health record of each placement (decodes only the file's last ones)."""
        if self._health is not None:
            return {h.placement: h for h in self._health}
        out: dict[str, Health] = {}
        for data, spans in reversed(self._health_raw):
            for a, b in reversed(spans):
                h = schemas.decode_health(data[a:b])
                out.setdefault(h.placement, h)
            if len(out) >= len(self.sensor_stats) and out:
                break
        return out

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

    def samples(self, placement: str, spans: list[tuple[int, int]] | None = None, *,
                columns: Iterable[str] | None = None) -> SampleTable:
        """The decoded samples of ``placement``, in file order, as contiguous arrays: every
        one, or (``spans``: session-time ranges, ns) those of the batches that overlap a span;
        every column, or those of ``columns`` the placement has (a 3-hour table of the three
        axes is a fifth smaller than one with the temperature too).

        Only chunks holding batches of this placement (and, with ``spans``, of a span) are
        decompressed. Their batches are copied a group of chunks at a time with one join per
        array (no numpy call per chunk or batch).
        """
        stats = self.sensor_stats.get(placement)
        if stats is None:
            return SampleTable(np.empty(0, np.int64), {}, np.empty(0, np.int64))
        names = (stats.column_names if columns is None
                 else tuple(c for c in stats.column_names if c in set(columns)))
        if spans is not None:
            ordered = sorted((int(a), int(b)) for a, b in spans)
            span_s = np.array([a for a, _b in ordered], dtype=np.int64)
            span_e = np.maximum.accumulate(np.array([b for _a, b in ordered], dtype=np.int64))
        # a batch's samples run ~0.1 s past its first one (its message time): a margin
        margin = 1_000_000_000
        parts: list[tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]] = []
        whole = None if spans is not None else (
            np.empty(stats.samples, dtype=np.int64),
            np.empty((len(names), stats.samples), dtype=np.float32))
        firsts: list[np.ndarray[Any, Any]] = []
        counts: list[np.ndarray[Any, Any]] = []
        wanted = self._ids(schemas.SAMPLES_PREFIX + placement)
        group: list[tuple[bytes, np.ndarray[Any, Any]]] = []
        size = 0

        def flush() -> None:
            nonlocal group, size
            if group:
                buf = b"".join(d for d, _o in group)
                shift = np.cumsum([0] + [len(d) for d, _o in group[:-1]])
                at = np.concatenate([o + k for (_d, o), k in zip(group, shift.tolist(),
                                                                   strict=True)])
                if spans is not None:
                    m = gather(np.frombuffer(buf, dtype=np.uint8), at, MSG_DTYPE)
                    j = np.searchsorted(span_e, m["log"].astype(np.int64), side="left")
                    inside = j < span_s.size
                    inside[inside] = span_s[j[inside]] <= m["pub"][inside].astype(np.int64)
                    at = at[inside]
                if at.size:
                    t, block, first, n = self._copy_batches(buf, at + 31, names)
                    firsts.append(first)
                    counts.append(n)
                    k = sum(int(c.sum()) for c in counts[:-1])
                    if whole is not None and k + t.shape[0] > whole[0].shape[0]:
                        counts.pop()  # more than counted: the file changed since it was opened
                        firsts.pop()
                    elif whole is not None:  # straight into the arrays sized by the counts
                        whole[0][k : k + t.shape[0]] = t
                        whole[1][:, k : k + t.shape[0]] = block
                    else:
                        parts.append((t, block))
            group, size = [], 0

        with open(self.path, "rb") as f:
            for chunk in self._chunks:
                if chunk.channels.isdisjoint(wanted):
                    continue
                if spans is not None:
                    k = int(np.searchsorted(span_e, chunk.start_ns, side="left"))
                    if k >= span_s.size or span_s[k] > chunk.end_ns + margin:
                        continue
                read = self._read_chunk(f, chunk)
                if read is None:
                    continue
                data, cids, offsets = read
                # Since format 2 the chunk holds only this placement's batches.
                sel = (offsets if chunk.channels <= wanted
                       else offsets[np.isin(cids, list(wanted))])
                group.append((data, sel))
                size += len(data)
                if size >= GROUP_BYTES:
                    flush()
            flush()
        if whole is not None:
            n = sum(int(c.sum()) for c in counts)
            if n != stats.samples:  # only if the file changed since it was opened
                whole = (whole[0][:n], whole[1][:, :n])
            batches = ((np.concatenate(firsts), np.concatenate(counts)) if firsts
                       else (np.empty(0, np.int64), np.empty(0, np.int64)))
            return SampleTable(whole[0], {name: whole[1][i] for i, name in enumerate(names)},
                               batches=batches)
        return sample_table(names, parts, firsts, counts)

    def _copy_batches(self, data: bytes, body: np.ndarray[Any, Any], names: tuple[str, ...]
                      ) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any],
                                 np.ndarray[Any, Any], np.ndarray[Any, Any]]:
        """The batches whose data start at ``body`` of ``data``: (times, columns in ``names``
        order, first index and samples of each batch)."""
        raw = np.frombuffer(data, dtype=np.uint8)
        h = gather(raw, body, _SB_DTYPE)
        n = h["n"].astype(np.int64)
        got = int(n.sum())
        names_len = h["names_len"].astype(np.int64)
        t_at = body + _SB_HEAD_SIZE + names_len
        starts, sizes = t_at.tolist(), n.tolist()
        mv = memoryview(data)
        # one join per array: the slices of every batch, back to back (no per-element gather)
        t = np.frombuffer(b"".join([mv[a : a + 8 * m] for a, m in zip(starts, sizes,
                                                                       strict=True)]), "<i8")
        delta = h["magic"] == _SB_V2_U32
        ends = np.cumsum(n)
        if delta.all():
            c = np.cumsum(t)
            t = c - np.repeat(np.concatenate([[0], c[ends[:-1] - 1]]), n)
        elif delta.any():
            # Version 2: differences, each batch's first one absolute. A cumulative sum
            # minus its value before each batch rebuilds them (version 1: the times).
            c = np.cumsum(np.where(np.repeat(delta, n), t, 0), dtype=np.int64)
            before = np.concatenate([[0], c[ends[:-1] - 1]])
            t = np.where(np.repeat(delta, n), c - np.repeat(before, n), t)
        block = np.empty((len(names), got), dtype=np.float32)
        uniform = bool((names_len == names_len[0]).all() and (h["ncols"] == h["ncols"][0]).all())
        if uniform and n.size > 1:  # the same column names in every batch
            width = int(names_len[0])
            at = (body + _SB_HEAD_SIZE).tolist()
            first = mv[at[0] : at[0] + width]
            uniform = all(mv[a : a + width] == first for a in at)
        stored = schemas.samples_header(data, int(body[0]))[2] if uniform else ()
        if uniform and set(names) <= set(stored):
            for i, name in enumerate(names):
                j = stored.index(name)
                block[i] = np.frombuffer(b"".join(
                    [mv[a + (8 + 4 * j) * m : a + (12 + 4 * j) * m]
                     for a, m in zip(starts, sizes, strict=True)]), "<f4")
        else:  # mixed column sets: one batch at a time, absent columns NaN
            col = {name: i for i, name in enumerate(names)}
            block[:] = np.nan
            p = 0
            for b in body.tolist():
                _f, tb, bn, values = schemas.decode_samples(data, b)
                for j, name in enumerate(bn):
                    if name in col:
                        block[col[name], p : p + tb.shape[0]] = values[j]
                p += tb.shape[0]
        mv.release()
        return t, block, h["first"].astype(np.int64), n

    def raw(self, placement: str) -> Iterator[RawChunk]:
        """The raw bytes of ``placement`` as received, with host receive times."""
        for m in self._iter(self._ids(schemas.RAW_PREFIX + placement)):
            yield RawChunk(placement, m.log_time, bytes(m.data))

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[Message]:
        """Every readable message (of ``topics``, if given) in file order."""
        if topics is None:
            return self._iter(None)
        wanted = set(topics)
        return self._iter({cid for cid, t in self._topics.items() if t in wanted})

    def topics(self) -> list[str]:
        """Every topic of the file."""
        return sorted(set(self._topics.values()))

    def messages_found(self) -> bool:
        """Whether any message could be read."""
        return bool(self._chunks)

    def message_counts(self, windows: Windows | None = None) -> dict[str, int]:
        """Readable messages per topic; with ``windows``, only those whose log time lies in
        one of its spans (from the message indexes of a file opened through its indexes)."""
        counts: dict[str, int] = {}
        spans = None if windows is None else np.array(windows.spans, np.int64).reshape(-1, 2)
        if spans is None and not self.indexed:
            for chunk in self._chunks:
                if chunk.cids is None:
                    continue
                uniq, n = np.unique(chunk.cids, return_counts=True)
                for cid, k in zip(uniq.tolist(), n.tolist(), strict=True):
                    topic = self._topics.get(cid)
                    if topic is not None:
                        counts[topic] = counts.get(topic, 0) + k
            return counts
        with open(self.path, "rb") as f:
            for chunk in self._chunks:
                for cid, times in self._index_times(f, chunk):
                    topic = self._topics.get(cid)
                    if topic is None:
                        continue
                    if spans is not None:
                        i = np.searchsorted(spans[:, 0], times, side="right") - 1
                        ok = (i >= 0) & (times <= spans[np.maximum(i, 0), 1])
                        k = int(ok.sum())
                    else:
                        k = int(times.size)
                    counts[topic] = counts.get(topic, 0) + k
        return {t: k for t, k in counts.items() if k}

    def trials(self) -> list[TrialRecord]:
        """Trial attempts rebuilt from the events ("Trial events" in docs/contracts.md); an
        attempt whose steady window lost samples, or whose events were lost, in a damaged
        part of the file is ``invalid`` and says so."""
        # a file recovered from a cut one ends where that one was cut
        cut = self.metadata.get(schemas.RECOVERED_RECORD, {}).get("truncated") == "True"
        records = build_trials(self.events, truncated=self.truncated or cut)
        if self.losses:
            mark_losses(records, self.events, self.losses)
        return records

    # -- opening ------------------------------------------------------------------------------

    def _open(self) -> None:
        try:
            with open(self.path, "rb") as f:
                size = os.fstat(f.fileno()).st_size
                if size == 0:
                    raise SessionFileError(f"{self.path} is too short to be a session file")
                with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                    contents = read_file(mm, size)
        except NotASessionError as exc:
            raise SessionFileError(f"{self.path} is {exc}") from None
        except OSError as exc:
            raise SessionFileError(f"cannot read {self.path}: {exc.strerror or exc}") from exc
        self._take(contents)

    def _take(self, c: Contents) -> None:
        self.library, self.truncated, self.indexed = c.library, c.truncated, c.indexed
        self._topics, self._health_raw = c.topics, c.health
        self._chunk_list, self._table = c.chunks, c.table
        self.events = c.events
        self.notes = list(c.notes)
        self.start_ns, self.end_ns = c.start_ns, c.end_ns
        damages = list(c.damages)
        for name, (media_type, data) in c.attachments.items():
            self.attachments[name] = data
            self.attachment_media_types[name] = media_type
        records: dict[str, dict[str, str]] = {}
        where: dict[str, tuple[int, int]] = {}
        for start, end, rec in c.metadata:
            records[rec.name] = dict(rec.metadata)
            where[rec.name] = (start, end)
        if c.indexed:
            self.metadata = records
        else:
            for name in [*records, *(n for n in c.copies if n not in records)]:
                copy = c.copies.get(name)
                if copy is None:
                    self.metadata[name] = records[name]
                    continue
                if name in records and records[name] != copy:
                    damages.append(Damage(*where[name], (
                        f"metadata record {name!r} differs from its checked copy; "
                        "the copy is used")))
                elif name not in records:
                    self.notes.append(f"metadata {name!r} from its checked copy (its record "
                                      "is lost)")
                self.metadata[name] = copy
        sensors = self.metadata.pop(schemas.SENSORS_RECORD, None)
        windows = Windows.from_record(self.metadata.get(schemas.RESUME_RECORD))
        found: list[Loss] = []
        if c.indexed and sensors is not None:
            try:
                self.sensor_stats = SensorStats.from_record(sensors)
            except ValueError:
                self.sensor_stats = {}
        if not c.indexed:
            found = self._count(c, windows)
        elif not self.sensor_stats:
            self._count_indexed(windows)
        for st in self.sensor_stats.values():
            if st.last_t_ns is not None and self.end_ns is not None:
                self.end_ns = max(self.end_ns, st.last_t_ns)
        if not c.indexed:
            found += losses(c, windows) + end_losses(c)
            if c.data_crc_ok is False and not damages:
                damages.append(Damage(0, c.data_end, (
                    "the data section CRC does not match, yet every record with a check of "
                    "its own is intact: a byte changed that only that CRC covers")))
        # what the file this one was copied from had lost (a seq hole is not seen in a file
        # opened through its indexes), and what a scan found: each loss once
        for name in (schemas.RESUME_RECORD, schemas.RECOVERED_RECORD):
            found += losses_from_text(self.metadata.get(name, {}).get("losses"))
        self.losses = sorted(set(found), key=lambda x: (x.topic, x.after_ns or -1))
        self.damages = merged_damages(damages)

    def _count(self, c: Contents, windows: Windows) -> list[Loss]:
        """Count the sample batches the scan found, per placement in one vectorised pass."""
        found: list[Loss] = []
        runs: dict[str, list[SampleRun]] = {}
        for run in c.samples:
            runs.setdefault(run.placement, []).append(run)
        for p, parts in runs.items():
            st = self.sensor_stats[p] = SensorStats(p)
            log = np.concatenate([r.log for r in parts])
            found += count_batches(st, join_heads([r.heads for r in parts]),
                                   np.concatenate([r.seqs for r in parts]), log,
                                   np.concatenate([r.pub for r in parts]), windows.wid(log))
        for cid, topic in c.topics.items():
            got = self.sensor_stats.get(topic[len(schemas.SAMPLES_PREFIX):]) \
                if topic.startswith(schemas.SAMPLES_PREFIX) else None
            if got is not None and cid in c.states:
                c.states[cid].missing = got.seq.missing
                c.states[cid].t_ns = got.last_t_ns
        return found

    def _count_indexed(self, windows: Windows) -> None:
        """A verified file without its sensors record: count its sample chunks."""
        with open(self.path, "rb") as f:
            for chunk in self._chunks:
                topics = {self._topics.get(c, "") for c in chunk.channels}
                placements = [t[len(schemas.SAMPLES_PREFIX):] for t in topics
                              if t.startswith(schemas.SAMPLES_PREFIX)]
                if not placements:
                    continue
                data = self._chunk_data(f, chunk)
                if data is None:
                    continue
                msgs = walk_records(data)
                raw = np.frombuffer(data, dtype=np.uint8)
                for p in placements:
                    sel = np.isin(msgs.cids, list(self._ids(schemas.SAMPLES_PREFIX + p)))
                    st = self.sensor_stats.setdefault(p, SensorStats(p))
                    count_batches(st, batch_heads(raw, msgs.offsets[sel]), msgs.seqs[sel],
                                  msgs.log[sel], msgs.pub[sel], windows.wid(msgs.log[sel]))

    # -- internals ----------------------------------------------------------------------------

    @property
    def _chunks(self) -> list[Chunk]:
        """Every readable chunk in file order (an indexed file's, made from its chunk index
        the first time they are needed: ``daq info`` never needs them)."""
        if self._table is not None:
            t, self._table = self._table, None
            starts, ends = t.start_ns.tolist(), t.end_ns.tolist()
            offs, lens, mil = t.offset.tolist(), t.length.tolist(), t.index_len.tolist()
            ptr, cids = t.entry_ptr.tolist(), t.entry_cid.tolist()
            self._chunk_list = [
                Chunk(o + REC.size, n - REC.size, frozenset(cids[ptr[i] : ptr[i + 1]]),
                      starts[i], ends[i], o + n, mil[i])
                for i, (o, n) in enumerate(zip(offs, lens, strict=True))]
        return self._chunk_list

    def _ids(self, topic: str) -> set[int]:
        return {cid for cid, t in self._topics.items() if t == topic}

    def _chunk_data(self, f: Any, chunk: Chunk) -> bytes | None:
        """A chunk's records. Opening checked every chunk (its CRC, or the data section CRC);
        a chunk that no longer decompresses (the file changed since) is reported and None."""
        f.seek(chunk.offset)
        body = f.read(chunk.length)
        try:
            return decompress_chunk(body, parse_chunk_head(body), self._zstd, check=False)
        except RecordError as exc:
            self.damages.append(Damage(chunk.offset - REC.size, chunk.offset + chunk.length,
                                       f"chunk changed since the file was opened ({exc})"))
            return None

    def _read_chunk(self, f: Any, chunk: Chunk
                    ) -> tuple[bytes, np.ndarray[Any, Any], np.ndarray[Any, Any]] | None:
        """A chunk's records, and its messages' channel ids and record offsets. A file opened
        through its indexes is read with the message indexes after each chunk, in one read
        (the data section CRC vouched for them); a scanned one has them from the scan."""
        if chunk.cids is not None and chunk.offsets is not None:
            data = self._chunk_data(f, chunk)
            return None if data is None else (data, chunk.cids, chunk.offsets)
        f.seek(chunk.offset)
        buf = f.read(chunk.length + chunk.index_len)
        body = memoryview(buf)[: chunk.length]
        try:
            data = decompress_chunk(body, parse_chunk_head(body), self._zstd, check=False)
        except RecordError as exc:
            self.damages.append(Damage(chunk.offset - REC.size, chunk.offset + chunk.length,
                                       f"chunk changed since the file was opened ({exc})"))
            return None
        cids, offsets = [], []
        pos, end = chunk.length, len(buf)
        while pos + REC.size <= end:
            _op, length = REC.unpack_from(buf, pos)
            cid, pairs = read_message_index(buf[pos + REC.size : pos + REC.size + length])
            cids.append(np.full(len(pairs), cid, dtype=np.uint16))
            offsets.append(pairs[:, 1])
            pos += REC.size + length
        if len(offsets) == 1:
            return data, cids[0], offsets[0]
        if not offsets:
            msgs = walk_records(data)
            return data, msgs.cids, msgs.offsets
        offs = np.concatenate(offsets)
        order = np.argsort(offs, kind="stable")
        return data, np.concatenate(cids)[order], offs[order]

    def _index_times(self, f: Any,
                     chunk: Chunk) -> list[tuple[int, np.ndarray[Any, Any]]]:
        """(channel id, log times) of each message index of a chunk; a scanned chunk's are
        read from its records."""
        if chunk.cids is not None:
            data = self._chunk_data(f, chunk)
            if data is None:
                return []
            msgs = walk_records(data)
            return [(c, msgs.log[msgs.cids == c]) for c in np.unique(msgs.cids).tolist()]
        f.seek(chunk.index_at)
        buf = f.read(chunk.index_len)
        out = []
        pos = 0
        while pos + REC.size <= len(buf):
            _op, length = REC.unpack_from(buf, pos)
            cid, pairs = read_message_index(buf[pos + REC.size : pos + REC.size + length])
            out.append((cid, pairs[:, 0]))
            pos += REC.size + length
        return out

    def _iter(self, wanted: set[int] | None) -> Iterator[Message]:
        with open(self.path, "rb") as f:
            for chunk in self._chunks:
                if wanted is not None and chunk.channels.isdisjoint(wanted):
                    continue
                read = self._read_chunk(f, chunk)
                if read is None:
                    continue
                data, cids, offsets = read
                sel = (np.arange(cids.size) if wanted is None or chunk.channels <= wanted
                       else np.flatnonzero(np.isin(cids, list(wanted))))
                raw = np.frombuffer(data, dtype=np.uint8)
                offs = offsets[sel]
                lengths = gather(raw, offs + 1, "<u8").tolist()
                seqs = gather(raw, offs + 11, "<u4").tolist()
                logs = gather(raw, offs + 15, "<u8").tolist()
                pubs = gather(raw, offs + 23, "<u8").tolist()
                mv = memoryview(data)
                for cid, off, length, seq, log, pub in zip(
                        cids[sel].tolist(), offs.tolist(), lengths, seqs, logs, pubs,
                        strict=True):
                    topic = self._topics.get(cid)
                    if topic is not None:
                        yield Message(topic, seq, log, pub, mv[off + 31 : off + 9 + length])


def open_session(path: str | os.PathLike[str]) -> Session:
    """Open a session file (complete, truncated or damaged); raises SessionFileError if it is
    not one."""
    return Session(path)
