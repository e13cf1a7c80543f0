"""Writing an MCAP file record by record, with every CRC that MCAP provides (the session
writer's record layer; the records' layouts are in ``daq.session.records``).

mcap's ``Writer`` keeps one open chunk for every channel and computes no data section CRC by
default; a session file needs chunks per channel group and every check the format offers. Its
record classes (``mcap.records``) and ``RecordBuilder`` are public API, so schemas, channels,
metadata, attachments and the summary go through mcap's classes; chunks, messages and message
indexes, the hot path, are packed with struct to the same bytes
(https://mcap.dev/spec, "Records").
"""

from __future__ import annotations

import itertools
import struct
import zlib
from collections.abc import Sequence
from typing import IO, Any

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from daq.session.records import (
    CHUNK_HEAD,
    FOOTER_SIZE,
    MAGIC,
    MI_HEAD,
    MSG_HEAD,
    MSG_HEAD_SIZE,
    REC,
)


class McapOut:
    """An MCAP file written record by record, with its data section CRC, chunk CRCs,
    attachment CRCs and summary CRC (all the checks MCAP has).

    ``chunk`` writes one chunk of messages with its message indexes; the summary (schemas,
    channels, statistics, chunk, attachment and metadata indexes, summary offsets) is written
    by ``finish``, as mcap's own writer lays it out.
    """

    def __init__(self, stream: IO[bytes]) -> None:
        self._stream = stream
        self.pos = 0  #: bytes written so far
        self._crc = 0  #: CRC of the data section so far
        self.schemas: list[Schema] = []
        self.channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._messages = 0
        self._t_min: int | None = None
        self._t_max = 0

    def _emit(self, data: bytes | memoryview) -> None:
        self._stream.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self.pos += len(data)

    def _record(self, rec: McapRecord) -> int:
        """Write one record through mcap's serialisation; returns its length in bytes."""
        rb = RecordBuilder()
        rec.write(rb)
        data = rb.end()  # type: ignore[no-untyped-call]
        self._emit(data)
        return len(data)

    def start(self, *, profile: str, library: str) -> None:
        """Magic and Header."""
        self._emit(MAGIC)
        self._record(Header(profile=profile, library=library))

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        """Write a Schema record; returns its id."""
        rec = Schema(id=len(self.schemas) + 1, data=data, encoding=encoding, name=name)
        self.schemas.append(rec)
        self._record(rec)
        return rec.id

    def channel(self, topic: str, encoding: str, schema_id: int,
                metadata: dict[str, str]) -> int:
        """Write a Channel record; returns its id."""
        rec = Channel(id=len(self.channels) + 1, topic=topic, message_encoding=encoding,
                      schema_id=schema_id, metadata=metadata)
        self.channels.append(rec)
        self._record(rec)
        return rec.id

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a Metadata record."""
        offset = self.pos
        length = self._record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def attachment(self, name: str, media_type: str, data: bytes, log_time: int) -> None:
        """Write an Attachment record (mcap's serialisation writes its CRC)."""
        offset = self.pos
        length = self._record(Attachment(create_time=0, log_time=log_time, name=name,
                                         media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(
            offset=offset, length=length, log_time=log_time, create_time=0,
            data_size=len(data), name=name, media_type=media_type))

    def chunk(self, cids: Sequence[int], seqs: Sequence[int], log_t: Sequence[int],
              pub_t: Sequence[int], datas: Sequence[bytes],
              compressor: zstandard.ZstdCompressor) -> tuple[bytes, list[int]]:
        """Write one zstd chunk of these messages and its message indexes (per channel, in
        order of first appearance, as mcap's writer orders them). Returns the uncompressed
        records and each message record's offset in them (the caller may count them)."""
        n = len(datas)
        lens_l = list(map(len, datas))
        w = MSG_HEAD_SIZE
        # message headers by struct, then each header followed by its data
        parts: list[Any] = [None] * (2 * n)
        parts[0::2] = map(MSG_HEAD.pack, itertools.repeat(Opcode.MESSAGE),
                          [ln + (w - REC.size) for ln in lens_l], cids, seqs, log_t, pub_t)
        parts[1::2] = datas
        records = b"".join(parts)
        offs_l = list(itertools.accumulate([ln + w for ln in lens_l[:-1]], initial=0))
        t_min, t_max = min(log_t), max(log_t)
        compressed: bytes = compressor.compress(records)
        start = self.pos
        name = b"zstd"
        body_len = CHUNK_HEAD.size + len(name) + 8 + len(compressed)
        self._emit(REC.pack(Opcode.CHUNK, body_len)
                   + CHUNK_HEAD.pack(t_min, t_max, len(records), zlib.crc32(records), len(name))
                   + name + struct.pack("<Q", len(compressed)))
        self._emit(compressed)
        chunk_length = self.pos - start
        index = ChunkIndex(
            message_start_time=t_min, message_end_time=t_max, chunk_start_offset=start,
            chunk_length=chunk_length, message_index_offsets={}, message_index_length=0,
            compression="zstd", compressed_size=len(compressed),
            uncompressed_size=len(records))
        mi_start = self.pos
        # per channel, in order of first appearance: (log time, offset) of its messages
        entries: dict[int, list[int]] = {}
        for cid, t, off in zip(cids, log_t, offs_l, strict=True):
            e = entries.get(cid)
            if e is None:
                e = entries[cid] = []
            e += (t, off)
        parts = []
        pos = mi_start
        for cid, e in entries.items():
            m = len(e) // 2
            index.message_index_offsets[cid] = pos
            rec = MI_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + 16 * m, cid, 16 * m)
            parts += [rec, struct.pack(f"<{2 * m}Q", *e)]
            pos += len(rec) + 16 * m
            self._counts[cid] = self._counts.get(cid, 0) + m
        self._emit(b"".join(parts))
        index.message_index_length = self.pos - mi_start
        self._chunk_indexes.append(index)
        self._messages += n
        self._t_min = t_min if self._t_min is None else min(self._t_min, t_min)
        self._t_max = max(self._t_max, t_max)
        return records, offs_l

    def finish(self) -> None:
        """DataEnd with the data section CRC, the summary, the footer with its CRC, magic."""
        self._record(DataEnd(data_section_crc=self._crc))
        summary_start = self.pos
        rb = RecordBuilder()
        offsets: list[SummaryOffset] = []
        stats = Statistics(
            message_count=self._messages, schema_count=len(self.schemas),
            channel_count=len(self.channels), attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._t_min or 0, message_end_time=self._t_max,
            channel_message_counts=dict(self._counts))
        groups: list[tuple[Opcode, Sequence[McapRecord]]] = [
            (Opcode.SCHEMA, self.schemas), (Opcode.CHANNEL, self.channels),
            (Opcode.STATISTICS, [stats]), (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes)]
        for opcode, recs in groups:
            begin = rb.count
            for rec in recs:
                rec.write(rb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                         group_length=rb.count - begin))
        offset_start = summary_start + rb.count
        for so in offsets:
            so.write(rb)
        summary = rb.end()  # type: ignore[no-untyped-call]
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                     offset_start), crc)
        self._stream.write(summary)
        self.pos += len(summary)
        rb = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=offset_start,
               summary_crc=crc).write(rb)
        footer: bytes = rb.end()  # type: ignore[no-untyped-call]
        self._stream.write(footer + MAGIC)
        self.pos += FOOTER_SIZE + len(MAGIC)
