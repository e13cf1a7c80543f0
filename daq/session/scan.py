"""Finding a session file's records: through its indexes when intact, else by scanning.

``read_file`` opens one of two ways (docs/session-format.md, "Reading"):

- **indexed**: a complete file whose summary CRC and data section CRC both check is intact in
  every byte, every chunk included. Its chunk, metadata and attachment indexes are used as
  they are, and only the small ``meta`` chunks (events, health, metadata copies) are
  decompressed.
- **scanned**: any other file (cut short, damaged, or of format 1 or 2, which have no data
  section CRC) is walked record by record. Every chunk is decompressed and its CRC checked; a
  chunk's message indexes and header times are checked against its records, and the records
  win. A record that does not parse is skipped by its length when a valid record follows it,
  else the scan moves on to the next offset where a record parses and checks (a chunk: its
  CRC), as XDF readers resynchronise. Each skipped byte range is a :class:`Damage`.

Both give a :class:`Contents` (``daq.session.contents``); the scan is
``daq.session.forward_scan``; ``daq.session.reader.Session`` makes the session of it.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import zstandard

from daq.session import schemas
from daq.session.contents import Contents, NotASessionError, check_library, crc32, read_meta
from daq.session.counts import ChannelState, Loss
from daq.session.forward_scan import ForwardScan
from daq.session.records import (
    MAGIC,
    REC,
    RecordError,
    Summary,
    decompress_chunk,
    message_spans,
    parse_attachment,
    parse_chunk_head,
    parse_header,
    parse_metadata,
    read_summary,
)


def read_file(mm: Any, size: int) -> Contents:
    """Everything readable in a session file's bytes ``mm`` (an mmap of ``size`` bytes)."""
    if size < len(MAGIC) + REC.size:
        raise NotASessionError("too short to be a session file")
    summary, why = read_summary(mm, size)
    if summary is not None and summary.data_crc and summary.data_end_offset:
        # The data section CRC (~0.3 s for a 3-hour file) runs beside the reading of the
        # indexes and meta chunks: zlib releases the GIL. Only a match keeps what they gave.
        with ThreadPoolExecutor(max_workers=1) as pool:
            crc = pool.submit(crc32, mm, summary.data_end_offset)
            try:
                indexed: Contents | None = _read_indexed(mm, summary)
            except (RecordError, ValueError, KeyError, TypeError):
                indexed = None  # impossible in a file whose CRCs check: scanned below
            ok = crc.result() == summary.data_crc
        if ok and indexed is not None:
            return indexed
    return ForwardScan(mm, size, summary, why).run()


def _read_indexed(mm: Any, summary: Summary) -> Contents:
    out = Contents(indexed=True, summary=summary)
    out.notes.append("complete; every byte checked (data section and summary CRCs)")
    _op, length = REC.unpack_from(mm, len(MAGIC))
    out.library = str(parse_header(mm[len(MAGIC) + REC.size: len(MAGIC) + REC.size + length])
                      .library)
    check_library(out.library, [c.topic for c in summary.channels])
    out.topics = {c.id: c.topic for c in summary.channels}
    for mi in summary.metadata_indexes:
        rec = parse_metadata(mm[mi.offset + REC.size : mi.offset + mi.length])
        out.metadata.append((mi.offset, mi.offset + mi.length, rec))
    for ai in summary.attachment_indexes:
        a = parse_attachment(mm[ai.offset + REC.size : ai.offset + ai.length])
        out.attachments[a.name] = (a.media_type, a.data)
    zstd = zstandard.ZstdDecompressor()
    table = summary.chunks
    if table is not None and len(table):
        out.table = table
        meta = np.array(sorted(c for c, t in out.topics.items() if schemas.is_meta_topic(t)))
        is_meta = np.logical_and.reduceat(np.isin(table.entry_cid, meta),
                                          table.entry_ptr[:-1])
        for i in np.flatnonzero(is_meta).tolist():
            at, length = int(table.offset[i]) + REC.size, int(table.length[i]) - REC.size
            body = mm[at : at + length]
            data = decompress_chunk(body, parse_chunk_head(body), zstd, check=False)
            read_meta(out, data, message_spans(data))
        out.span(int(table.start_ns.min()), int(table.end_ns.max()))
    stats = summary.statistics
    if stats is not None and stats.message_count:
        out.span(stats.message_start_time, stats.message_end_time)
    return out


def losses(contents: Contents, windows: Any) -> list[Loss]:
    """Holes in the sequence numbers that lie within one copied window (a gap between two
    windows of a resumed file was never copied), and what the summary's statistics say is
    missing at the end."""
    out: list[Loss] = []
    for h in contents.holes:
        if h.after_ns is None:  # before the first message: lost, unless never copied
            if windows.wid(np.array([h.before_ns]))[0] == 0:
                out.append(Loss(h.topic, None, h.before_ns, h.missing))
            continue
        w = windows.wid(np.array([h.after_ns, h.before_ns]))
        if w[0] == w[1]:
            out.append(Loss(h.topic, h.after_ns, h.before_ns, h.missing))
    return out


def end_losses(contents: Contents) -> list[Loss]:
    """Messages missing after the last one the scan found of a channel (a damaged last
    chunk): from the summary's statistics, or else from the damaged chunks' own indexes."""
    summary = contents.summary
    if contents.indexed:
        return []
    missing: dict[int, int] = {}
    if summary is not None and summary.statistics is not None:
        for cid, n in summary.statistics.channel_message_counts.items():
            st = contents.states.get(cid, ChannelState())
            missing[cid] = n - st.seen - st.missing
    else:
        for cid, n, t0 in contents.index_lost:
            st = contents.states.get(cid, ChannelState())
            if st.t_ns is None or t0 > st.t_ns:
                missing[cid] = missing.get(cid, 0) + n
    out = []
    for cid, n in missing.items():
        topic = contents.topics.get(cid)
        if n > 0 and topic is not None:
            out.append(Loss(topic, contents.states.get(cid, ChannelState()).t_ns, None, n))
    return out
