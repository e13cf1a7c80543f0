"""The forward scan of a session file that is not intact (cut short, damaged, or of format 1
or 2): every record walked, every chunk decompressed and checked, resynchronising past what
does not parse (docs/session-format.md, "Reading"; the overview is in ``daq.session.scan``).
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
import zstandard
from mcap.opcode import Opcode
from mcap.records import Channel

from daq.session import schemas
from daq.session.contents import (
    FOOTER_AT,
    NAMES,
    OPS,
    WINDOW,
    Chunk,
    Contents,
    Damage,
    Hole,
    NotASessionError,
    SampleRun,
    check_library,
    checked_topic,
    crc32,
    read_meta,
)
from daq.session.counts import ChannelState, batch_heads
from daq.session.records import (
    CHUNK_HEAD,
    DATA_END_SIZE,
    FOOTER_SIZE,
    MAGIC,
    MAX_RECORD,
    OPCODES,
    REC,
    ChunkHead,
    ChunkMessages,
    RecordError,
    Summary,
    decompress_chunk,
    messages_at,
    parse_attachment,
    parse_channel,
    parse_chunk_head,
    parse_data_end,
    parse_header,
    parse_metadata,
    parse_schema,
    read_message_index,
    walk_records,
)


class ForwardScan:
    """One walk over the records of a file that could not be opened through its indexes."""

    def __init__(self, mm: Any, size: int, summary: Summary | None, why: str) -> None:
        self.mm, self.size = mm, size
        self.out = Contents(summary=summary)
        self.zstd = zstandard.ZstdDecompressor()
        self.why = why
        # a chunk waits for the message index records that follow it
        self.pending: tuple[int, int, ChunkHead | None, str] | None = None
        self.indexes: list[tuple[int, np.ndarray[Any, Any]]] = []
        self.index_end = 0
        self.schema_names: dict[int, str] = {}
        self.n_channels = 0
        self.numbered = False  #: channel ids follow the records' order (format 2 and later)
        if summary is not None:
            self.out.topics = {c.id: c.topic for c in summary.channels}

    def run(self) -> Contents:
        out, mm, size = self.out, self.mm, self.size
        head = bytes(mm[: len(MAGIC)])
        if head != MAGIC:
            # one damaged byte leaves the other seven: still an MCAP file
            if sum(a == b for a, b in zip(head, MAGIC, strict=False)) < len(MAGIC) - 1 \
                    and not self._header_at(len(MAGIC)):
                raise NotASessionError("not an MCAP file, so not a session file")
            out.damages.append(Damage(0, len(MAGIC), "the leading magic bytes are damaged"))
        pos = len(MAGIC)
        seen_header = False
        while True:
            if pos >= size:
                out.truncated = True
                self._note_cut("the file ends without its footer")
                break
            if pos + REC.size > size:
                out.truncated = True
                self._note_cut("the file ends in the middle of a record")
                break
            op, length = REC.unpack_from(mm, pos)
            end = pos + REC.size + length
            if op == Opcode.CHUNK and (end > size or not self._chunk_fits(pos, end)):
                inner = self._inner_end(pos)
                if inner is not None and inner != end:
                    # the record length is damaged, the chunk's own lengths and CRC are not
                    self._flush_chunk()
                    out.damages.append(Damage(pos + 1, pos + REC.size, (
                        "chunk record length field damaged; the chunk's own lengths were used "
                        "and its CRC checks")))
                    end, length = inner, inner - pos - REC.size
            if op not in OPCODES or length > MAX_RECORD or end > size:
                nxt = self._next_record(pos + 1)
                if nxt is None:
                    if op in OPCODES and end > size:
                        out.truncated = True
                        self._note_cut("the file ends in the middle of a record")
                    else:
                        out.truncated = True
                        self._flush_chunk()
                        out.damages.append(Damage(pos, size, "unreadable to the end"))
                    break
                self._flush_chunk()
                out.damages.append(Damage(pos, nxt, "unreadable bytes (no record starts "
                                                    "there: a length field or header damaged)"))
                pos = nxt
                continue
            body = mm[pos + REC.size : end]
            try:
                if op == Opcode.MESSAGE_INDEX and self.pending is not None:
                    self.indexes.append(read_message_index(body))
                    self.index_end = end
                    pos = end
                    continue
                self._flush_chunk()
                if not seen_header and op != Opcode.HEADER:
                    out.damages.append(Damage(len(MAGIC), pos, "the header is damaged"))
                    seen_header = True
                if op == Opcode.HEADER:
                    if seen_header:
                        raise RecordError("a second header")
                    seen_header = True
                    out.library = str(parse_header(body).library)
                    version = out.library.rpartition("/")[2]
                    self.numbered = out.library.startswith(schemas.LIBRARY_PREFIX) and \
                        version.isdigit() and int(version) >= 2
                elif op == Opcode.CHUNK:
                    self.pending = (pos, end, parse_chunk_head(body), "")
                elif op == Opcode.CHANNEL:
                    self._channel(pos, end, parse_channel(body))
                elif op == Opcode.SCHEMA:
                    sc = parse_schema(body)
                    self.schema_names[sc.id] = sc.name
                elif op == Opcode.METADATA:
                    out.metadata.append((pos, end, parse_metadata(body)))
                elif op == Opcode.ATTACHMENT:
                    try:
                        a = parse_attachment(body)
                    except RecordError as exc:
                        raise RecordError(f"{exc}; not used") from None
                    out.attachments[a.name] = (a.media_type, a.data)
                elif op == Opcode.DATA_END:
                    self._data_end(pos, parse_data_end(body))
                    break
                elif op == Opcode.FOOTER:
                    if bytes(mm[end : end + len(MAGIC)]) != MAGIC:
                        out.damages.append(Damage(end, size, "the closing magic is damaged"))
                    break
                elif op == Opcode.MESSAGE_INDEX:
                    raise RecordError("a message index without its chunk")
                # other records (summary records in the data section) are not ours: skipped
            except RecordError as exc:
                if op == Opcode.CHUNK:
                    self.pending = (pos, end, None, str(exc))
                    pos = end if self._starts_record(end) else self._resync(pos, end, exc)
                    continue
                what = f"{NAMES.get(op, 'record')}: {exc}"
                nxt = end if self._starts_record(end) else self._next_record(pos + 1)
                out.damages.append(Damage(pos, nxt if nxt is not None else size, what))
                if nxt is None:
                    out.truncated = True
                    break
                pos = nxt
                continue
            pos = end
        self._flush_chunk()
        check_library(out.library, list(out.topics.values()))
        out.notes.append(f"scanned record by record: {len(out.chunks)} chunks decompressed, "
                         "each CRC and message index checked against its records")
        return out

    # -- helpers ------------------------------------------------------------------------------

    def _channel(self, pos: int, end: int, ch: Channel) -> None:
        """Take a channel record, checked against the session's topic grammar: a record
        whose fields disagree is damaged, and its topic is rebuilt from the fields that
        agree (channel ids count the records from 1, in file order, since format 2)."""
        out = self.out
        self.n_channels += 1
        cid, topic = ch.id, ch.topic
        why = ""
        if self.numbered and cid != self.n_channels:
            why = f"its id reads {cid}, its place says {self.n_channels}"
            cid = self.n_channels
        checked = checked_topic(ch, self.schema_names.get(ch.schema_id))
        if checked is None:
            why = why or f"its fields do not describe a session topic ({ch.topic!r})"
            topic = ""
        elif checked != ch.topic:
            why = f"its topic reads {ch.topic!r}, its other fields say {checked!r}"
            topic = checked
        known = out.topics.get(cid) if out.summary is not None else None
        if known is not None:
            if known != ch.topic or why:
                out.damages.append(Damage(pos, end, (
                    f"channel record {cid} damaged ({why or ch.topic!r}); the checked "
                    f"summary's {known!r} is used")))
            return
        if why:
            out.damages.append(Damage(pos, end, f"channel record {cid} damaged: {why}" + (
                f"; {topic!r} is used" if topic else "; its messages cannot be read")))
        if topic:
            out.topics[cid] = topic

    def _note_cut(self, why: str) -> None:
        self._flush_chunk()
        self.out.notes.append(f"cut short: {why}; read up to the last complete record")

    def _resync(self, pos: int, end: int, exc: Exception) -> int:
        nxt = self._next_record(pos + 1)
        return self.size if nxt is None else nxt

    def _data_end(self, pos: int, crc: int) -> None:
        out = self.out
        if crc:
            out.data_crc_ok = crc32(self.mm, pos) == crc
            out.data_end = pos
        if out.summary is None and self.size >= FOOTER_AT \
                and bytes(self.mm[self.size - len(MAGIC):]) == MAGIC:
            out.damages.append(Damage(pos + DATA_END_SIZE, self.size, (
                f"{self.why}; the summary is not used (every record was checked instead)")))
        elif not crc:
            out.notes.append("format without a data section CRC: every chunk was checked by "
                             "its CRC")
        if self.size >= FOOTER_AT and bytes(self.mm[self.size - len(MAGIC):]) == MAGIC:
            return
        at = self.size - len(MAGIC) - FOOTER_SIZE
        if at > pos and REC.unpack_from(self.mm, at) == (Opcode.FOOTER, FOOTER_SIZE - REC.size):
            out.damages.append(Damage(self.size - len(MAGIC), self.size,
                                      "the closing magic bytes are damaged"))
        else:
            out.truncated = True

    def _chunk_fits(self, pos: int, end: int) -> bool:
        try:
            parse_chunk_head(self.mm[pos + REC.size : end])
            return True
        except RecordError:
            return False

    def _inner_end(self, pos: int) -> int | None:
        """Where a chunk ends by its own header fields, if its records check there."""
        at = pos + REC.size
        if at + CHUNK_HEAD.size > self.size:
            return None
        clen: int = CHUNK_HEAD.unpack_from(self.mm, at)[4]
        if clen > 64 or at + CHUNK_HEAD.size + clen + 8 > self.size:
            return None
        dlen: int = struct.unpack_from("<Q", self.mm, at + CHUNK_HEAD.size + clen)[0]
        end = at + CHUNK_HEAD.size + clen + 8 + dlen
        if end > self.size:
            return None
        body = self.mm[at:end]
        try:
            decompress_chunk(body, parse_chunk_head(body), self.zstd)
        except RecordError:
            return None
        return end

    def _header_at(self, pos: int) -> bool:
        try:
            op, length = REC.unpack_from(self.mm, pos)
            if op != Opcode.HEADER or pos + REC.size + length > self.size:
                return False
            lib = parse_header(self.mm[pos + REC.size : pos + REC.size + length]).library
            return str(lib).startswith(schemas.LIBRARY_PREFIX)
        except (RecordError, ValueError):
            return False

    def _starts_record(self, pos: int, depth: int = 1) -> bool:
        """Whether a plausible record (or the end of the file) starts at ``pos``."""
        if pos == self.size:
            return True
        if pos + REC.size > self.size:
            return False
        op, length = REC.unpack_from(self.mm, pos)
        end = pos + REC.size + length
        if op not in OPCODES or op == Opcode.HEADER or end > self.size:
            return False
        body = self.mm[pos + REC.size : end]
        try:
            if op == Opcode.CHUNK:
                head = parse_chunk_head(body)
                if depth > 1:  # a candidate found by the scan: its CRC must check
                    decompress_chunk(body, head, self.zstd)
                    return True
            elif op == Opcode.ATTACHMENT:
                parse_attachment(body)
                return True
            elif op == Opcode.MESSAGE_INDEX:
                read_message_index(body)
            elif op == Opcode.METADATA:
                parse_metadata(body)
            elif op == Opcode.CHANNEL:
                parse_channel(body)
            elif op == Opcode.SCHEMA:
                parse_schema(body)
            elif op == Opcode.DATA_END:
                parse_data_end(body)
            elif op == Opcode.FOOTER:
                return bool(end + len(MAGIC) == self.size)
            elif op == Opcode.MESSAGE:
                return False  # we never write messages outside chunks
        except (RecordError, ValueError):
            return False
        return depth <= 1 or self._starts_record(end, depth - 1)

    def _next_record(self, start: int) -> int | None:
        """The next offset at or after ``start`` where a record parses and checks."""
        size = self.size
        pos = start
        while pos + REC.size <= size:
            stop = min(size - REC.size + 1, pos + WINDOW)
            # a copy of the window: a view would pin the mmap open
            raw = np.frombuffer(self.mm[pos : stop + REC.size - 1], dtype=np.uint8)
            n = stop - pos
            # candidates: a known opcode and a length below 4 GiB (its top bytes zero)
            hi = [raw[k : n + k] for k in range(5, 9)]
            mask = (np.isin(raw[:n], OPS) & (hi[0] == 0) & (hi[1] == 0) & (hi[2] == 0)
                    & (hi[3] == 0))
            for c in (np.flatnonzero(mask) + pos).tolist():
                if self._starts_record(c, depth=2):
                    return int(c)
            pos = stop
        return None

    def _flush_chunk(self) -> None:
        """Read the pending chunk, now that its message indexes are known."""
        if self.pending is None:
            return
        (pos, end, head, error), self.pending = self.pending, None
        indexes, self.indexes = self.indexes, []
        out = self.out
        index_cids = {c for c, _p in indexes}
        try:
            if head is None:
                raise RecordError(error)
            body = self.mm[pos + REC.size : end]
            data = decompress_chunk(body, head, self.zstd)
        except RecordError as exc:
            for cid, pairs in indexes:  # what the damaged chunk held, by its intact indexes
                if pairs.size:
                    out.index_lost.append((cid, len(pairs), int(pairs[:, 0].min())))
            topics, span = self._held(pos, index_cids)
            out.damages.append(Damage(pos, max(end, self.index_end) if indexes else end,
                                      f"chunk skipped: {exc}", topics, span))
            return
        msgs = self._check_messages(pos, data, indexes)
        for ch in msgs.channels:  # format 1: channel records inside the chunk
            out.topics[ch.id] = ch.topic
        if msgs.size:
            lo, hi = int(msgs.log.min()), int(msgs.log.max())
            if (lo, hi) != (head.start_ns, head.end_ns):
                out.damages.append(Damage(pos, pos + REC.size + 16, (
                    f"chunk header times ({head.start_ns}-{head.end_ns} ns) disagree with its "
                    f"messages ({lo}-{hi} ns); the messages' times are used")))
            out.span(lo, max(hi, int(msgs.pub.max())))
        chunk = Chunk(pos + REC.size, end - pos - REC.size,
                      frozenset(np.unique(msgs.cids).tolist()), head.start_ns, head.end_ns,
                      cids=msgs.cids, offsets=msgs.offsets)
        out.chunks.append(chunk)
        try:
            self._read_messages(data, msgs)
        except (ValueError, TypeError, KeyError) as exc:  # CRC-valid, yet not ours
            out.chunks.pop()
            out.damages.append(Damage(pos, end, f"chunk with messages that do not decode "
                                                f"({exc})"))

    def _held(self, pos: int, cids: set[int]) -> tuple[tuple[str, ...], tuple[int, int] | None]:
        """Which topics and times a damaged chunk held, as far as anything says."""
        summary = self.out.summary
        span = None
        table = summary.chunks if summary is not None else None
        i = table.at(pos) if table is not None else None
        if table is not None and i is not None:
            cids = cids or set(table.channels(i))
            span = (int(table.start_ns[i]), int(table.end_ns[i]))
        return tuple(sorted(self.out.topics.get(c, f"channel {c}") for c in cids)), span

    def _check_messages(self, pos: int, data: bytes,
                        indexes: list[tuple[int, np.ndarray[Any, Any]]]) -> ChunkMessages:
        """The chunk's messages from its records; its message indexes checked against them."""
        if not indexes:
            return walk_records(data)
        if len(indexes) == 1:
            offs, times = indexes[0][1][:, 1], indexes[0][1][:, 0]
        else:
            offs = np.concatenate([p[:, 1] for _c, p in indexes])
            times = np.concatenate([p[:, 0] for _c, p in indexes])
        try:
            msgs = messages_at(data, offs)
        except RecordError as exc:
            self.out.damages.append(Damage(pos, self.index_end, (
                f"message index of the chunk at byte {pos} does not match its records "
                f"({exc}); the records are used")))
            return walk_records(data)
        # each index entry names its message's channel and time: the records must agree
        if len(indexes) == 1:
            agree = bool((msgs.cids == indexes[0][0]).all()) and \
                np.array_equal(np.sort(times), np.sort(msgs.log))
        else:
            order = np.argsort(offs, kind="stable")
            cids = np.concatenate([np.full(len(p), c, np.uint16) for c, p in indexes])[order]
            agree = np.array_equal(cids, msgs.cids) and np.array_equal(times[order], msgs.log)
        if not agree:
            self.out.damages.append(Damage(pos, self.index_end, (
                f"message index of the chunk at byte {pos} names other channels or times "
                "than its records; the records are used")))
        return msgs

    def _read_messages(self, data: bytes, msgs: ChunkMessages) -> None:
        out = self.out
        cids = msgs.cids
        c0 = int(cids[0])
        groups: list[tuple[int, Any]] = (
            [(c0, slice(None))] if bool((cids == c0).all())
            else [(c, np.flatnonzero(cids == c)) for c in np.unique(cids).tolist()])
        meta: list[int] = []
        raw = None
        for cid, sel in groups:
            topic = out.topics.get(cid)
            n = int(msgs.offsets[sel].size)
            if topic is None:
                out.damages.append(Damage(0, 0, (
                    f"{n} messages on channel {cid}, whose channel record is lost; they "
                    "cannot be read")))
                continue
            state = out.states.setdefault(cid, ChannelState())
            heads = msgs.heads[sel]
            if schemas.is_meta_topic(topic):
                meta.append(cid)
            if topic.startswith(schemas.SAMPLES_PREFIX):
                state.seen += n  # counted with the batches, once windows are known
                raw = np.frombuffer(data, dtype=np.uint8) if raw is None else raw
                out.samples.append(SampleRun(
                    topic[len(schemas.SAMPLES_PREFIX):], batch_heads(raw, msgs.offsets[sel]),
                    heads["seq"].astype(np.int64), heads["log"].astype(np.int64),
                    heads["pub"].astype(np.int64)))
                continue
            # sequence numbers: a hole means messages of this channel are missing
            seq = heads["seq"]
            first, last = int(seq[0]), int(seq[-1])
            if first > state.seq + 1:
                out.holes.append(Hole(topic, state.t_ns, int(heads["log"][0]),
                                      first - state.seq - 1))
                state.missing += first - state.seq - 1
            if last - first != n - 1:
                d = np.diff(seq.astype(np.int64))
                for i in np.flatnonzero(d > 1).tolist():
                    out.holes.append(Hole(topic, int(heads["log"][i]),
                                          int(heads["log"][i + 1]), int(d[i]) - 1))
                    state.missing += int(d[i]) - 1
            state.seq, state.t_ns = max(state.seq, last), int(heads["log"][-1])
            state.seen += n
        if meta:
            spans = [(c, o + 31, e) for c, o, e in zip(
                cids.tolist(), msgs.offsets.tolist(), msgs.ends.tolist(), strict=True)
                if c in meta]
            read_meta(out, data, spans)
