"""MCAP records parsed one at a time, strictly, with every CRC that MCAP provides: a record
that does not consume exactly its length is damaged (for the reader's scan). Their layouts
here are shared with the writer's record layer, ``daq.session.mcap_out``
(https://mcap.dev/spec, "Records").
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"


#: opcode, record length
REC = struct.Struct("<BQ")


#: start, end, uncompressed size, uncompressed crc, length of the compression name
CHUNK_HEAD = struct.Struct("<QQQII")


#: opcode, record length, channel id, sequence, log time, publish time (a message record)
MSG_HEAD = struct.Struct("<BQHIQQ")


MSG_HEAD_SIZE = MSG_HEAD.size  # 31


#: opcode, record length, channel id, byte length of the (log time, offset) pairs
MI_HEAD = struct.Struct("<BQHI")


FOOTER_SIZE = REC.size + 8 + 8 + 4  # 29


DATA_END_SIZE = REC.size + 4  # 13


#: Every opcode of MCAP version 0; a record with another opcode is damage.
OPCODES = frozenset(int(op) for op in Opcode)


#: A record longer than this is damage, not a record of ours (chunks close at 4 MiB).
MAX_RECORD = 1 << 31


class RecordError(ValueError):
    """A record that does not parse as its opcode says."""


def _exact(cls: Any, body: bytes | memoryview) -> Any:
    data = bytes(body)
    stream = ReadDataStream(io.BytesIO(data))
    try:
        rec = cls.read(stream)
    except Exception as exc:  # mcap raises EndOfFile, struct.error, UnicodeDecodeError ...
        raise RecordError(f"{cls.__name__} record does not parse ({exc})") from None
    if stream.count != len(data):
        raise RecordError(f"{cls.__name__} record is {len(data)} bytes, its fields "
                          f"{stream.count}")
    return rec


def parse_header(body: bytes | memoryview) -> Header:
    """A Header record's body."""
    return _exact(Header, body)  # type: ignore[no-any-return]


def parse_channel(body: bytes | memoryview) -> Channel:
    """A Channel record's body."""
    return _exact(Channel, body)  # type: ignore[no-any-return]


def parse_schema(body: bytes | memoryview) -> Schema:
    """A Schema record's body."""
    return _exact(Schema, body)  # type: ignore[no-any-return]


def parse_metadata(body: bytes | memoryview) -> Metadata:
    """A Metadata record's body."""
    return _exact(Metadata, body)  # type: ignore[no-any-return]


def parse_attachment(body: bytes | memoryview) -> Attachment:
    """An Attachment record's body, its CRC checked (mcap's own reader skips it)."""
    rec = _exact(Attachment, body)
    (crc,) = struct.unpack_from("<I", body, len(body) - 4)
    if crc and zlib.crc32(body[: len(body) - 4]) != crc:
        raise RecordError(f"attachment {rec.name!r}: CRC mismatch")
    return rec  # type: ignore[no-any-return]


def parse_data_end(body: bytes | memoryview) -> int:
    """The data section CRC of a DataEnd record's body (0: not written)."""
    return int(_exact(DataEnd, body).data_section_crc)


_SUMMARY_TYPES: dict[int, Any] = {
    Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.STATISTICS: Statistics,
    Opcode.CHUNK_INDEX: ChunkIndex, Opcode.ATTACHMENT_INDEX: AttachmentIndex,
    Opcode.METADATA_INDEX: MetadataIndex, Opcode.SUMMARY_OFFSET: SummaryOffset,
}


@dataclass
class Summary:
    """The summary section of a complete file, read only when its CRC checks."""

    schemas: list[Schema] = field(default_factory=list)
    channels: list[Channel] = field(default_factory=list)
    statistics: Statistics | None = None
    chunks: ChunkTable | None = None  #: the chunk indexes, as arrays
    attachment_indexes: list[AttachmentIndex] = field(default_factory=list)
    metadata_indexes: list[MetadataIndex] = field(default_factory=list)
    summary_start: int = 0
    data_end_offset: int = 0  #: where the DataEnd record starts (0: not found)
    data_crc: int = 0  #: the data section CRC stored in DataEnd (0: none)


def read_summary(mm: Any, size: int) -> tuple[Summary | None, str]:
    """The summary of a complete file and "" , or None and why it cannot be used."""
    if size < len(MAGIC) * 2 + FOOTER_SIZE or mm[size - len(MAGIC) : size] != MAGIC:
        return None, "the file has no footer (cut short)"
    at = size - len(MAGIC) - FOOTER_SIZE
    op, length = REC.unpack_from(mm, at)
    if op != Opcode.FOOTER or length != FOOTER_SIZE - REC.size:
        return None, "the footer is damaged"
    footer: Footer = _exact(Footer, mm[at + REC.size : at + FOOTER_SIZE])
    start = footer.summary_start
    if not len(MAGIC) < start <= at or footer.summary_crc == 0:
        return None, "the footer gives no checked summary"
    with memoryview(mm) as view, view[start:at] as summary_bytes:
        crc = zlib.crc32(summary_bytes)
    crc = zlib.crc32(mm[at : at + REC.size + 16], crc)
    if crc != footer.summary_crc:
        return None, "the summary section is damaged (CRC mismatch)"
    out = Summary(summary_start=start)
    pos = start
    chunk_index_at: list[int] = []
    try:
        while pos < at:
            op, length = REC.unpack_from(mm, pos)
            if op == Opcode.CHUNK_INDEX:
                # the largest group by far: parsed with numpy below
                chunk_index_at.append(pos - start)
                pos += REC.size + length
                continue
            cls = _SUMMARY_TYPES.get(op)
            if cls is not None:
                rec = _exact(cls, mm[pos + REC.size : pos + REC.size + length])
                if op == Opcode.SCHEMA:
                    out.schemas.append(rec)
                elif op == Opcode.CHANNEL:
                    out.channels.append(rec)
                elif op == Opcode.STATISTICS:
                    out.statistics = rec
                elif op == Opcode.ATTACHMENT_INDEX:
                    out.attachment_indexes.append(rec)
                elif op == Opcode.METADATA_INDEX:
                    out.metadata_indexes.append(rec)
            pos += REC.size + length
        out.chunks = read_chunk_table(mm[start:at], chunk_index_at)
    except (RecordError, struct.error, UnicodeDecodeError) as exc:
        return None, f"the summary section does not parse ({exc})"
    de = start - DATA_END_SIZE
    if de > len(MAGIC) and REC.unpack_from(mm, de) == (Opcode.DATA_END, 4):
        out.data_end_offset = de
        out.data_crc = parse_data_end(mm[de + REC.size : de + DATA_END_SIZE])
    return out, ""


@dataclass(frozen=True)
class ChunkHead:
    """The fixed fields of a chunk record and where its compressed records are."""

    start_ns: int
    end_ns: int
    uncompressed_size: int
    crc: int
    compression: str
    data_at: int  #: offset of the compressed records inside the chunk body
    data_len: int


def parse_chunk_head(body: bytes | memoryview) -> ChunkHead:
    """The header fields of a chunk record's body (raises RecordError if they do not fit)."""
    if len(body) < CHUNK_HEAD.size + 8:
        raise RecordError("chunk record too short")
    start, end, usize, crc, clen = CHUNK_HEAD.unpack_from(body, 0)
    at = CHUNK_HEAD.size + clen
    if at + 8 > len(body):
        raise RecordError("chunk header: compression name runs past the record")
    try:
        compression = bytes(body[CHUNK_HEAD.size : at]).decode()
    except UnicodeDecodeError:
        raise RecordError("chunk header: compression name is not text") from None
    (dlen,) = struct.unpack_from("<Q", body, at)
    if at + 8 + dlen != len(body):
        raise RecordError("chunk header: records length does not match the record")
    return ChunkHead(start, end, usize, crc, compression, at + 8, dlen)


def decompress_chunk(body: bytes | memoryview, head: ChunkHead,
                     zstd: zstandard.ZstdDecompressor, *, check: bool = True) -> bytes:
    """The records of a chunk, their CRC checked (``check``); raises RecordError if damaged.

    The uncompressed size of the header is not trusted: a zstd frame carries its own, and the
    CRC decides whether the records are intact.
    """
    records = body[head.data_at : head.data_at + head.data_len]
    try:
        if head.compression == "zstd":
            data = zstd.decompress(records)
        elif head.compression == "":
            data = bytes(records)
        else:
            raise RecordError(f"unknown chunk compression {head.compression!r}")
    except zstandard.ZstdError as exc:
        raise RecordError(f"chunk does not decompress ({exc})") from None
    if check and head.crc and zlib.crc32(data) != head.crc:
        raise RecordError("chunk CRC mismatch")
    return data


#: A message record's header: opcode, length, channel id, sequence, log time, publish time.
MSG_DTYPE = np.dtype([("op", "u1"), ("length", "<u8"), ("cid", "<u2"), ("seq", "<u4"),
                      ("log", "<u8"), ("pub", "<u8")])  # packed: 31 bytes


_AR_MSG = np.arange(MSG_HEAD_SIZE)


@dataclass
class ChunkMessages:
    """Every message record of a decompressed chunk, in record order: where each starts,
    and its header fields (one structured array, gathered in one numpy call)."""

    offsets: np.ndarray[Any, np.dtype[np.int64]]  #: record start in the chunk data
    heads: np.ndarray[Any, Any]  #: MSG_DTYPE per message
    channels: list[Channel] = field(default_factory=list)  #: channel records inside (format 1)

    @property
    def size(self) -> int:
        return int(self.offsets.size)

    @property
    def cids(self) -> np.ndarray[Any, Any]:
        return self.heads["cid"]

    @property
    def seqs(self) -> np.ndarray[Any, Any]:
        return self.heads["seq"].astype(np.int64)

    @property
    def log(self) -> np.ndarray[Any, Any]:
        return self.heads["log"].astype(np.int64)

    @property
    def pub(self) -> np.ndarray[Any, Any]:
        return self.heads["pub"].astype(np.int64)

    @property
    def ends(self) -> np.ndarray[Any, Any]:
        """One past each record's last byte."""
        ends: np.ndarray[Any, Any] = self.offsets + REC.size + self.heads["length"].astype(
            np.int64)
        return ends


def gather(raw: np.ndarray[Any, Any], at: np.ndarray[Any, Any], dtype: Any) -> Any:
    """Values of ``dtype`` (a plain or packed structured dtype) at the unaligned byte offsets
    ``at`` of a uint8 buffer, in one fancy-indexing call."""
    width = np.dtype(dtype).itemsize
    idx = np.asarray(at, dtype=np.int64)[:, None] + np.arange(width)
    return raw[idx].view(dtype).reshape(-1)


def _heads(raw: np.ndarray[Any, Any], offs: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    return raw[offs[:, None] + _AR_MSG].view(MSG_DTYPE).reshape(-1)


def messages_at(data: bytes, offsets: np.ndarray[Any, Any]) -> ChunkMessages:
    """The message records at ``offsets`` of ``data`` (from a message index), checked: each
    is a message record that fits, and together with the channel records between them they
    tile the chunk. Raises RecordError if the offsets do not describe the records."""
    offs = np.sort(np.asarray(offsets, dtype=np.int64))
    size = len(data)
    if offs.size == 0:
        return walk_records(data)
    if int(offs[0]) < 0 or int(offs[-1]) + MSG_HEAD_SIZE > size:
        raise RecordError("message index points outside its chunk")
    raw = np.frombuffer(data, dtype=np.uint8)
    heads = _heads(raw, offs)
    if not (heads["op"] == Opcode.MESSAGE).all():
        raise RecordError("message index points at a record that is not a message")
    lengths = heads["length"].astype(np.int64)
    ends = offs + REC.size + lengths
    if (lengths < MSG_HEAD_SIZE - REC.size).any() or (ends > size).any():
        raise RecordError("message record runs past its chunk")
    channels: list[Channel] = []
    if int(offs[0]) != 0 or int(ends[-1]) != size or not np.array_equal(offs[1:], ends[:-1]):
        # Bytes between the indexed messages: they must be whole non-message records (the
        # channel records of format 1), or the index left messages out.
        gaps = np.flatnonzero(offs[1:] != ends[:-1])
        spans = [(0, int(offs[0]))] + [(int(ends[i]), int(offs[i + 1])) for i in gaps.tolist()]
        spans.append((int(ends[-1]), size))
        for lo, hi in spans:
            if lo > hi:
                raise RecordError("message records overlap")
            if lo < hi:
                between = walk_records(data[lo:hi])
                if between.size:
                    raise RecordError("message index leaves out messages of its chunk")
                channels += between.channels
    return ChunkMessages(offs, heads, channels)


def walk_records(data: bytes) -> ChunkMessages:
    """Every message record of a chunk's records, walking them one by one (trusting only the
    records). Raises RecordError at the first record that does not fit."""
    offs: list[int] = []
    channels: list[Channel] = []
    pos, size = 0, len(data)
    unpack = REC.unpack_from
    while pos < size:
        if pos + REC.size > size:
            raise RecordError("record header runs past the end of its chunk")
        op, length = unpack(data, pos)
        end = pos + REC.size + length
        if end > size or op not in OPCODES:
            raise RecordError("record runs past the end of its chunk")
        if op == Opcode.MESSAGE:
            if length < MSG_HEAD_SIZE - REC.size:
                raise RecordError("message record too short")
            offs.append(pos)
        elif op == Opcode.CHANNEL:
            channels.append(parse_channel(data[pos + REC.size : end]))
        pos = end
    offsets = np.array(offs, dtype=np.int64)
    return ChunkMessages(offsets, _heads(np.frombuffer(data, dtype=np.uint8), offsets),
                         channels)


def message_spans(data: bytes) -> list[tuple[int, int, int]]:
    """(channel id, start, end) of the data of every message of a small chunk, in plain
    Python (a few messages: cheaper than numpy's per-call cost)."""
    out = []
    pos, size = 0, len(data)
    unpack = REC.unpack_from
    while pos + REC.size <= size:
        op, length = unpack(data, pos)
        end = pos + REC.size + length
        if end > size or op not in OPCODES:
            raise RecordError("record runs past the end of its chunk")
        if op == Opcode.MESSAGE:
            (cid,) = _CID.unpack_from(data, pos + REC.size)
            out.append((cid, pos + MSG_HEAD_SIZE, end))
        pos = end
    if pos != size:
        raise RecordError("record header runs past the end of its chunk")
    return out


_CID = struct.Struct("<H")


@dataclass
class ChunkTable:
    """The chunk indexes of a summary, as arrays (a 3-hour session has ~50 000 of them)."""

    start_ns: np.ndarray[Any, np.dtype[np.int64]]
    end_ns: np.ndarray[Any, np.dtype[np.int64]]
    offset: np.ndarray[Any, np.dtype[np.int64]]  #: where each chunk record starts
    length: np.ndarray[Any, np.dtype[np.int64]]  #: of the chunk record
    index_len: np.ndarray[Any, np.dtype[np.int64]]  #: of its message index records
    entry_ptr: np.ndarray[Any, np.dtype[np.int64]]  #: chunk i's channels: entries ptr[i]:ptr[i+1]
    entry_cid: np.ndarray[Any, np.dtype[np.int64]]

    def __len__(self) -> int:
        return int(self.offset.size)

    def channels(self, i: int) -> frozenset[int]:
        """The channel ids of chunk ``i``."""
        return frozenset(self.entry_cid[self.entry_ptr[i] : self.entry_ptr[i + 1]].tolist())

    def at(self, offset: int) -> int | None:
        """The number of the chunk whose record starts at ``offset``."""
        i = int(np.searchsorted(self.offset, offset))
        return i if i < self.offset.size and int(self.offset[i]) == offset else None


_CI_FIXED = np.dtype([("start", "<u8"), ("end", "<u8"), ("offset", "<u8"),
                      ("length", "<u8"), ("map_len", "<u4")])  # packed: 36 bytes


_CI_ENTRY = np.dtype([("cid", "<u2"), ("offset", "<u8")])


_CI_TAIL = np.dtype([("mi_len", "<u8"), ("clen", "<u4")])


def read_chunk_table(summary: bytes | memoryview, at: list[int]) -> ChunkTable:
    """The ChunkIndex records starting at ``at`` of a summary's bytes, parsed with a few
    numpy gathers (each record's fields checked against its length)."""
    raw = np.frombuffer(summary, dtype=np.uint8)
    o = np.array(at, dtype=np.int64)
    if o.size == 0:
        e = np.empty(0, dtype=np.int64)
        return ChunkTable(e, e, e, e, e, np.zeros(1, np.int64), e)
    rec_len = gather(raw, o + 1, "<u8").astype(np.int64)
    if int((o + REC.size + rec_len).max()) > raw.size:
        raise RecordError("chunk index runs past the summary")
    f = gather(raw, o + REC.size, _CI_FIXED)
    map_len = f["map_len"].astype(np.int64)
    if (map_len % 10).any() or (REC.size + 36 + map_len + 12 > REC.size + rec_len).any():
        raise RecordError("chunk index record does not parse")
    k = map_len // 10
    ptr = np.concatenate([[0], np.cumsum(k)])
    first = o + REC.size + 36
    entries = gather(raw, np.repeat(first - 10 * ptr[:-1], k) + 10 * np.arange(int(ptr[-1])),
                     _CI_ENTRY)
    tail = gather(raw, first + map_len, _CI_TAIL)
    if not np.array_equal(first + map_len + 12 + tail["clen"].astype(np.int64) + 16,
                          o + REC.size + rec_len):
        raise RecordError("chunk index record does not parse")
    order = np.argsort(f["offset"], kind="stable")
    if not (order == np.arange(order.size)).all():  # in file order, as written
        raise RecordError("chunk indexes out of file order")
    return ChunkTable(f["start"].astype(np.int64), f["end"].astype(np.int64),
                      f["offset"].astype(np.int64), f["length"].astype(np.int64),
                      tail["mi_len"].astype(np.int64), ptr, entries["cid"].astype(np.int64))


def read_message_index(body: bytes | memoryview) -> tuple[int, np.ndarray[Any, Any]]:
    """(channel id, (n, 2) array of log time and offset) of a MessageIndex record's body."""
    if len(body) < 6:
        raise RecordError("message index too short")
    cid, rlen = struct.unpack_from("<HI", body, 0)
    if rlen % 16 or 6 + rlen != len(body):
        raise RecordError("message index length does not match its record")
    pairs = np.frombuffer(body, dtype="<u8", count=rlen // 8, offset=6).reshape(-1, 2)
    return int(cid), pairs.astype(np.int64)
