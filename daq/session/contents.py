"""What reading a session file finds, whichever way it was read (``daq.session.scan``): its
chunks, sample runs, holes and damaged byte ranges, as :class:`Contents`.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from mcap.opcode import Opcode
from mcap.records import Channel, Metadata

from daq.session import schemas
from daq.session.counts import BatchHeads, ChannelState
from daq.session.records import (
    MAGIC,
    OPCODES,
    REC,
    ChunkTable,
    Summary,
    parse_channel,
)
from daq.stream import Event

OPS = np.array(sorted(OPCODES), dtype=np.uint8)


WINDOW = 1 << 20  # bytes searched per numpy pass when resynchronising


@dataclass(frozen=True)
class Damage:
    """A part of the file that could not be used: bytes ``start``-``end``, what was wrong,
    and, for a chunk, the topics and message times (session ns) it held if anything says."""

    start: int
    end: int
    what: str
    topics: tuple[str, ...] = ()
    span_ns: tuple[int, int] | None = None

    def describe(self, t0_ns: int = 0) -> str:
        """One line: bytes, what it held (times in s since ``t0_ns``), what was wrong."""
        held = ""
        if self.topics:
            held = " (" + ", ".join(self.topics)
            if self.span_ns is not None:
                a, b = ((t - t0_ns) / 1e9 for t in self.span_ns)
                held += f", {a:.1f}-{b:.1f} s"
            held += ")"
        return f"bytes {self.start}-{self.end}{held}: {self.what}"

    def __str__(self) -> str:
        return self.describe()


@dataclass
class Chunk:
    """One readable chunk: where it is, which channels it holds, its messages if known."""

    offset: int  #: of the chunk record's body in the file
    length: int
    channels: frozenset[int]
    start_ns: int
    end_ns: int
    index_at: int = 0  #: where its message index records are (indexed files), 0: none
    index_len: int = 0
    #: channel ids and record offsets of its messages (scanned files; indexed files find
    #: them in the message indexes when the chunk is read)
    cids: np.ndarray[Any, np.dtype[np.uint16]] | None = None
    offsets: np.ndarray[Any, np.dtype[np.int64]] | None = None


@dataclass
class SampleRun:
    """One chunk's batches of one placement, as the first pass saw them (for counting)."""

    placement: str
    heads: BatchHeads
    seqs: np.ndarray[Any, Any]
    log: np.ndarray[Any, Any]
    pub: np.ndarray[Any, Any]


@dataclass
class Hole:
    """A jump in one channel's sequence numbers: ``missing`` messages between two kept ones."""

    topic: str
    after_ns: int | None
    before_ns: int
    missing: int


@dataclass
class Contents:
    """What a file holds, found by either way of opening it."""

    library: str = ""
    indexed: bool = False  #: opened through its verified indexes
    truncated: bool = False  #: the file ends before its footer
    topics: dict[int, str] = field(default_factory=dict)
    metadata: list[tuple[int, int, Metadata]] = field(default_factory=list)  #: start, end, rec
    copies: dict[str, dict[str, str]] = field(default_factory=dict)  #: checked copies
    attachments: dict[str, tuple[str, bytes]] = field(default_factory=dict)
    chunks: list[Chunk] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    health: list[tuple[bytes, list[tuple[int, int]]]] = field(default_factory=list)
    samples: list[SampleRun] = field(default_factory=list)
    holes: list[Hole] = field(default_factory=list)
    #: per channel: messages seen (scanned files), to compare with the summary's statistics
    states: dict[int, ChannelState] = field(default_factory=dict)
    damages: list[Damage] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  #: how the file was read, in words
    data_crc_ok: bool | None = None  #: whether the data section CRC checks (None: none)
    data_end: int = 0  #: offset of the DataEnd record, when found
    table: ChunkTable | None = None  #: an indexed file's chunks, made into ``chunks`` on use
    #: damaged chunks whose message indexes survive: channel id, messages, first log time
    index_lost: list[tuple[int, int, int]] = field(default_factory=list)
    summary: Summary | None = None
    start_ns: int | None = None
    end_ns: int | None = None

    def span(self, lo: int, hi: int) -> None:
        self.start_ns = lo if self.start_ns is None else min(self.start_ns, lo)
        self.end_ns = hi if self.end_ns is None else max(self.end_ns, hi)


class NotASessionError(Exception):
    """The file is not an MCAP file, or one written by another program."""


def crc32(mm: Any, end: int) -> int:
    """CRC-32 of ``mm[:end]`` without copying it (a memoryview, released at once)."""
    with memoryview(mm) as view, view[:end] as head:
        return zlib.crc32(head)


def check_library(library: str, topics: list[str]) -> None:
    if library.startswith(schemas.LIBRARY_PREFIX):
        return
    ours = any(t.startswith((schemas.SAMPLES_PREFIX, schemas.RAW_PREFIX)) or
               t == schemas.EVENTS_TOPIC for t in topics)
    if not ours:
        raise NotASessionError(f"an MCAP file written by {library or 'an unknown program'}, "
                          "not a wbv-lab session file")


def read_meta(out: Contents, data: bytes, spans: list[tuple[int, int, int]]) -> None:
    """Events (decoded), health (kept encoded until asked for) and metadata copies of a meta
    chunk's messages (channel id, start and end of their data)."""
    health: list[tuple[int, int]] = []
    topics = out.topics
    for cid, start, end in spans:
        topic = topics.get(cid)
        if topic == schemas.EVENTS_TOPIC:
            out.events.append(schemas.decode_event(data[start:end]))
        elif topic == schemas.HEALTH_TOPIC:
            health.append((start, end))
        elif topic == schemas.METADATA_TOPIC:
            name, meta = schemas.decode_metadata_copy(data[start:end])
            out.copies[name] = meta
    if health:
        out.health.append((data, health))


def checked_topic(ch: Channel, schema_name: str | None) -> str | None:
    """The topic a channel record's fields agree on: its own when its encoding and placement
    match it, else one rebuilt from the encoding, schema and placement; None if neither."""
    placement = dict(ch.metadata).get("placement")

    def agrees(topic: str) -> bool:
        try:
            encoding, _schema, meta = schemas.channel_spec(topic)
        except ValueError:
            return False
        return encoding == ch.message_encoding and placement == meta.get("placement")

    if agrees(ch.topic):
        return str(ch.topic)
    by_kind = {schemas.RAW_ENCODING: schemas.RAW_PREFIX,
               schemas.SAMPLES_ENCODING: schemas.SAMPLES_PREFIX}
    candidates = [by_kind[ch.message_encoding] + placement] if (
        ch.message_encoding in by_kind and placement) else []
    by_schema = {"wbv.PreviewSample": schemas.PREVIEW_PREFIX + (placement or ""),
                 "wbv.Event": schemas.EVENTS_TOPIC, "wbv.Health": schemas.HEALTH_TOPIC,
                 "wbv.Metadata": schemas.METADATA_TOPIC}
    if schema_name in by_schema:
        candidates.append(by_schema[schema_name])
    return next((c for c in candidates if agrees(c)), None)


FOOTER_AT = len(MAGIC) * 2 + REC.size


NAMES = {Opcode.METADATA: "metadata record", Opcode.ATTACHMENT: "attachment",
          Opcode.CHANNEL: "channel record", Opcode.SCHEMA: "schema record",
          Opcode.HEADER: "header", Opcode.DATA_END: "data end record",
          Opcode.MESSAGE_INDEX: "message index", Opcode.FOOTER: "footer"}


def parse_channel_record(body: bytes) -> Channel:
    """A Channel record (re-exported for tests)."""
    return parse_channel(body)
