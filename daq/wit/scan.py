"""The resync scanner: which bytes of a WIT stream are valid frames.

Resync follows the rule of ``docs/witmotion.md``: a candidate is a 0x55 followed by a known TYPE;
a valid candidate claims its bytes, an invalid one costs ONE byte. Where valid candidates
overlap (only in corrupted data) the one whose end lands on the start of another valid
frame ("anchored") wins, then a checksummed frame wins over an unchecked packet, then the
earlier one. That keeps an intact frame from being swallowed by lookalike garbage in front
of it. Every decision looks only forward, so any split of a stream into reads decodes to
the same frames; decisions that need bytes not yet received are carried to the next feed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from daq.wit.frames import (
    FRAME_LEN,
    HEADER,
    N_WORDS,
    PACKET_TYPES,
    PITCH_LIMIT_RAW,
    PKT_LEN,
    STANDARD_TYPES,
    STD_LEN,
    TYPE_PACKET,
)

_T = TypeVar("_T", bound=np.generic)


@dataclass
class ScanResult:
    """The frames a scan accepted, and where the undecided bytes begin."""

    offsets: NDArray[np.int64]  #: sorted stream offsets of the accepted frames
    types: NDArray[np.uint8]  #: their TYPE bytes
    words: NDArray[np.int16]  #: (N, 9) payload words of the accepted frames
    cut: int  #: bytes from here on are undecided and go to the next feed
    checksum_errors: int  #: failed standard candidates before ``cut`` outside any frame


def _strided(buf: NDArray[np.uint8], dtype: str, offset: int, size: int) -> NDArray[np.void]:
    """One ``dtype`` item starting at every byte ``offset + i`` of ``buf``, i < n - size + 1.

    Gathering items of such an overlapping view is one small memcpy per item: far cheaper
    than 2-D fancy indexing of a sliding window.
    """
    n = max(int(buf.shape[0]) - size + 1, 0)
    view: NDArray[np.void] = np.ndarray(
        shape=(n,), dtype=dtype, buffer=buf, offset=offset if n else 0, strides=(1,)
    )
    return view


# Byte-lane masks for summing the eight payload bytes of a frame held in one uint64.
_LANES8 = np.uint64(0x00FF00FF00FF00FF)
_SUM16 = np.uint64(0x0001000100010001)


def _sum_byte(payload: NDArray[np.uint64], type_byte: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """SUM byte of standard frames from their payloads (one uint64 each) and TYPE bytes."""
    # Add byte pairs into four 16-bit lanes (<= 510 each), then all lanes into the top lane
    # with one multiply: the sum of the eight payload bytes, without carries between lanes.
    # An aligned copy first (payload is often a strided view of the stream), then in-place
    # steps: fewer fresh temporaries (page faults cost as much as the arithmetic).
    total = payload.astype(np.uint64)
    odd = total >> np.uint64(8)
    total &= _LANES8
    odd &= _LANES8
    total += odd
    total *= _SUM16
    total >>= np.uint64(48)
    out: NDArray[np.uint8] = total.astype(np.uint8)
    out += type_byte  # the rest of the sum in uint8, which wraps like the SUM byte
    out += np.uint8(HEADER)
    return out


def _checksum_ok(
    buf: NDArray[np.uint8], s: NDArray[np.int64]
) -> tuple[NDArray[np.bool_], NDArray[np.uint64]]:
    """SUM check of standard candidates at ``s``, and their payloads as one uint64 each."""
    payload: NDArray[np.uint64] = _strided(buf, "<u8", 2, STD_LEN)[s].view(np.uint64)
    ok: NDArray[np.bool_] = _sum_byte(payload, buf[s + 1]) == buf[s + 10]
    return ok, payload


def _packet_ok(buf: NDArray[np.uint8], p: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Range checks of 20-byte candidates at ``p`` (they carry no checksum)."""
    rp = _strided(buf, f"V{PKT_LEN}", 0, PKT_LEN)[p].view(np.uint8).reshape(-1, PKT_LEN)
    # Acceleration and roll/yaw fill the whole int16 range, so the checks left are
    # |pitch| <= 90 deg for 0x61 and a register address below 0x100 for 0x71.
    pitch = rp[:, 16].astype(np.int32) | (rp[:, 17].astype(np.int8).astype(np.int32) << 8)
    ok: NDArray[np.bool_] = np.where(
        rp[:, 1] == TYPE_PACKET, np.abs(pitch) <= PITCH_LIMIT_RAW, rp[:, 3] == 0
    )
    return ok


@dataclass
class _Clusters:
    """Valid candidates that overlap others, kept compact: only these need resolving.

    ``idx`` indexes the valid candidates around every overlap (sorted); ``first`` tells which
    of them opens a cluster; ``multi`` which of them belong to a cluster of two or more.
    """

    idx: NDArray[np.int64]
    first: NDArray[np.bool_]
    multi: NDArray[np.bool_]  #: over all valid candidates

    @classmethod
    def find(cls, vs: NDArray[np.int64], lens: NDArray[np.uint8]) -> _Clusters | None:
        """Clusters of the valid candidates starting at ``vs``, ``lens`` bytes long."""
        # Any overlap shows between neighbours (if i overlaps j > i, so does i + 1), and a
        # frame spans at most PKT_LEN positions, so clusters lie within PKT_LEN candidates
        # of a neighbour overlap: the clean stretches between them are never looked at.
        ov = _neighbour_overlaps(vs, lens)
        if not ov.size:
            return None
        win = (ov[:, None] + np.arange(-PKT_LEN, PKT_LEN + 2)).ravel()
        idx = np.unique(win[(win >= 0) & (win < vs.shape[0])])
        runmax = np.maximum.accumulate(vs[idx] + lens[idx])
        first = np.concatenate(([True], vs[idx[1:]] >= runmax[:-1]))
        in_multi = ~first
        in_multi[:-1] |= ~first[1:]
        multi = np.zeros(vs.shape[0], dtype=bool)
        multi[idx[in_multi]] = True
        return cls(idx, first, multi)

    def start_of(self, i: int) -> int:
        """Index of the first candidate of the cluster holding candidate ``i``."""
        if not self.multi[i]:
            return i
        k = int(np.searchsorted(self.idx, i))
        return int(self.idx[np.flatnonzero(self.first[: k + 1])[-1]])


def _neighbour_overlaps(vs: NDArray[np.int64], lens: NDArray[np.uint8]) -> NDArray[np.int64]:
    """Indices i at which candidate i + 1 starts before candidate i ends.

    Block by block: a read-sized temporary would grow the heap by a read's worth of fresh
    pages, which cost more to fault in than the comparison itself.
    """
    last = int(vs.shape[0]) - 1  # the last candidate has no next one
    parts = []
    for a in range(0, last, _BLOCK):
        b = min(a + _BLOCK, last)
        parts.append(a + np.flatnonzero(vs[a + 1 : b + 1] - vs[a:b] < lens[a:b]))
    if len(parts) < 2:
        return parts[0] if parts else _NO_POS
    return np.concatenate(parts)


def _last_true_before(mask: NDArray[np.bool_], i: int) -> int:
    """Largest j < i with mask[j], or -1; looks back in growing windows (usually one)."""
    hi, step = i, 64
    while hi > 0:
        lo = max(0, hi - step)
        hits = np.flatnonzero(mask[lo:hi])
        if hits.size:
            return lo + int(hits[-1])
        hi, step = lo, step * 4
    return -1


_MIN_RUN = 8  # frames: a shorter lattice is not worth leaving the careful path for
_WINDOW = 2048  # bytes of careful scanning before trying the lattice again
_BLOCK = 16384  # frames per block of lattice checks: temporaries of <= 128 KiB


_NO_POS = np.zeros(0, dtype=np.int64)  # no positions (empty: nothing can write into it)


# Whether the header and TYPE bytes, read as one little-endian uint16, open a frame of
# the given length: one table look-up per frame instead of several comparisons.
_HEAD_OK: dict[int, NDArray[np.bool_]] = {
    ln: np.zeros(1 << 16, dtype=bool) for ln in (STD_LEN, PKT_LEN)
}
for _t in (*STANDARD_TYPES, *PACKET_TYPES):
    _HEAD_OK[int(FRAME_LEN[_t])][HEADER | _t << 8] = True
del _t


def _lattice_ok(buf: NDArray[np.uint8], pos: int, m: int, length: int) -> NDArray[np.bool_]:
    """Validity of the ``m`` back-to-back frames of ``length`` bytes from ``pos``.

    Strided views of the rows and a table look-up: this is the cost of a clean stream.
    """
    rows = buf[pos : pos + m * length].reshape(m, length)
    head = np.ndarray(shape=(m,), dtype="<u2", buffer=buf, offset=pos, strides=(length,))
    ok: NDArray[np.bool_] = np.take(_HEAD_OK[length], head)
    if length == STD_LEN:
        payload: NDArray[np.uint64] = np.ndarray(
            shape=(m,), dtype="<u8", buffer=buf, offset=pos + 2, strides=(length,)
        )
        ok &= _sum_byte(payload, rows[:, 1]) == rows[:, 10]
    else:
        pitch = rows[:, 16].astype(np.int32) | (rows[:, 17].view(np.int8).astype(np.int32) << 8)
        in_range: NDArray[np.bool_] = np.where(
            rows[:, 1] == TYPE_PACKET, np.abs(pitch) <= PITCH_LIMIT_RAW, rows[:, 3] == 0
        )
        ok &= in_range
    return ok


def _lattice_run(buf: NDArray[np.uint8], pos: int, length: int) -> tuple[int, NDArray[np.int64]]:
    """Number of valid back-to-back frames from ``pos``, and the 0x55 bytes inside them.

    The second result holds the positions of every 0x55 byte within those frames except
    their own headers: the only other places a candidate can start. Blocks grow from 256
    frames (short runs stay cheap) to at most ``_BLOCK`` frames, so every temporary stays
    small and cache-resident: fresh large arrays cost more in page faults than in compute.
    """
    total, block = 0, 256
    avail = (int(buf.shape[0]) - pos) // length
    inner: list[NDArray[np.int64]] = []
    while total < avail:
        m = min(block, avail - total)
        at = pos + total * length
        ok = _lattice_ok(buf, at, m, length)
        good = m if ok.all() else int(np.argmin(ok))
        is_hdr = buf[at : at + good * length] == HEADER
        is_hdr[::length] = False  # the lattice headers themselves, validated above
        inner.append(np.flatnonzero(is_hdr) + at)
        total += good
        if good < m:
            break
        block = min(block * 4, _BLOCK)
    if len(inner) < 2:
        return total, inner[0] if inner else _NO_POS
    return total, np.concatenate(inner)


@dataclass
class _Found:
    """Valid candidates of a stretch of the buffer, and its standard ones that failed SUM."""

    starts: NDArray[np.int64]
    lens: NDArray[np.uint8]  #: 11 or 20: a small type keeps this cheap
    bad_sum: NDArray[np.int64]


def _careful(buf: NDArray[np.uint8], hdr: NDArray[np.int64]) -> _Found:
    """Validate the 0x55 positions ``hdr`` one by one (by gathers)."""
    n = int(buf.shape[0])
    hdr = hdr[hdr < n - 1]
    flen = FRAME_LEN[buf[hdr + 1]]
    keep = (flen > 0) & (hdr + flen <= n)
    cand, clen = hdr[keep], flen[keep]
    std = clen == STD_LEN
    s = cand[std]
    sum_ok, _ = _checksum_ok(buf, s)
    valid = np.empty(cand.shape[0], dtype=bool)
    valid[std] = sum_ok
    valid[~std] = _packet_ok(buf, cand[~std])
    return _Found(cand[valid], clen[valid].astype(np.uint8), s[~sum_ok])


def _with_lattice(inside: _Found, pos: int, run: int, length: int) -> _Found:
    """``inside`` (valid candidates starting within the lattice frames, never on one of their
    headers) merged in order with the ``run`` lattice frames of ``length`` bytes from ``pos``.
    """
    k = int(inside.starts.shape[0])
    total = run + k
    lens = np.full(total, length, dtype=np.uint8)
    if not k:
        return _Found(np.arange(pos, pos + run * length, length), lens, inside.bad_sum)
    # Candidate j lands in slot j + (number of lattice frames starting before it).
    slot = (inside.starts - pos) // length + 1 + np.arange(k)
    lens[slot] = inside.lens

    def value(j: NDArray[np.int64]) -> NDArray[np.int64]:
        """The start that belongs in slots ``j``: a candidate's own, or its lattice frame's."""
        c = np.searchsorted(slot, j)  # candidates in slots before j
        own = slot[np.minimum(c, k - 1)] == j
        return np.where(own, inside.starts[np.minimum(c, k - 1)], pos + length * (j - c))

    # Write the differences between neighbouring starts, then sum them up in place: one
    # array, no lattice copy to insert into. Neighbouring lattice frames differ by
    # ``length``; only the slots at and just after each candidate differ otherwise.
    starts = np.full(total, length, dtype=np.int64)
    starts[0] = pos  # slot 0 is the first lattice frame: candidates start after it
    odd = np.union1d(slot, slot + 1)
    odd = odd[odd < total]
    starts[odd] = value(odd) - value(odd - 1)
    np.cumsum(starts, out=starts)
    return _Found(starts, lens, inside.bad_sum)


def _find(buf: NDArray[np.uint8]) -> _Found:
    """Every valid complete candidate in ``buf``, found stretch by stretch.

    Candidates are defined by position alone, so splitting the buffer into stretches finds
    exactly the same set: lattice stretches (clean frames back to back) are validated with
    strided views, and only the 0x55 bytes inside their payloads, and the broken stretches,
    take the careful path.
    """
    n = int(buf.shape[0])
    parts: list[_Found] = []
    pos = 0
    while pos < n - 1:
        length = int(FRAME_LEN[buf[pos + 1]]) if buf[pos] == HEADER else 0
        run, inner = _lattice_run(buf, pos, length) if length else (0, _NO_POS)
        if run >= _MIN_RUN:
            end = pos + run * length
            # The lattice headers themselves are already validated.
            parts.append(_with_lattice(_careful(buf, inner), pos, run, length))
            pos = end
            continue
        end = min(n, pos + _WINDOW)
        hdr = pos + np.flatnonzero(buf[pos:end] == HEADER)
        f = _careful(buf, hdr)
        if not (f.starts.size or f.bad_sum.size):
            pos = end  # nothing here (typically the partial frame at the end of a read)
            continue
        # Go back to the lattice at the first valid frame after the break that starts one.
        for h in f.starts[f.starts > pos][:8].tolist():
            ln = int(FRAME_LEN[buf[h + 1]])
            if h + _MIN_RUN * ln <= n and _lattice_ok(buf, h, _MIN_RUN, ln).all():
                end = h
                keep = f.starts < h
                f = _Found(f.starts[keep], f.lens[keep], f.bad_sum[f.bad_sum < h])
                break
        parts.append(f)
        pos = end
    if len(parts) == 1:
        return parts[0]
    if not parts:
        empty = np.zeros(0, dtype=np.int64)
        return _Found(empty, np.zeros(0, dtype=np.uint8), empty)
    return _Found(
        np.concatenate([p.starts for p in parts]),
        np.concatenate([p.lens for p in parts]),
        np.concatenate([p.bad_sum for p in parts]),
    )


def scan(buf: NDArray[np.uint8], final: bool, prev_std: bool | None, base: int) -> ScanResult:
    """Find and validate candidate frames in ``buf`` and pick the frames (see module doc).

    ``base`` is the stream offset of ``buf[0]``. The clean case (frames back to back, no
    valid candidates overlapping) costs a few vectorised passes; the cluster rules run only
    on the few candidates around overlaps.
    """
    buf = np.ascontiguousarray(buf)
    n = int(buf.shape[0])
    cut = n
    if not final and n:
        if buf[n - 1] == HEADER:
            cut = n - 1  # the TYPE byte has not arrived yet
        # Only the last PKT_LEN bytes can hold a candidate that runs past the end.
        lo = max(0, n - PKT_LEN)
        th = lo + np.flatnonzero(buf[lo : n - 1] == HEADER)
        tl = FRAME_LEN[buf[th + 1]]
        short = th[(tl > 0) & (th + tl > n)]
        if short.size:
            cut = min(cut, int(short[0]))
    found = _find(buf)
    vs = found.starts  # candidate i spans vs[i] .. vs[i] + found.lens[i]

    cl = _Clusters.find(vs, found.lens)
    if not final:
        while True:
            # An overlap with undecided bytes, or an anchor not yet known, must wait. Only
            # frames starting within PKT_LEN of the cut can reach it.
            lo = int(np.searchsorted(vs, cut - PKT_LEN))
            hi = int(np.searchsorted(vs, cut))
            tail = vs[lo:hi] + found.lens[lo:hi]
            bad = tail > cut
            if cl is not None:
                bad |= cl.multi[lo:hi] & (tail >= cut)
            if not bad.any():
                break
            first = lo + int(np.flatnonzero(bad)[0])
            cut = int(vs[cl.start_of(first) if cl is not None else first])
    n_live = int(np.searchsorted(vs, cut))
    starts, lens = vs[:n_live], found.lens[:n_live]
    if cl is not None:
        accepted = ~cl.multi[:n_live]
        _resolve_clusters(vs, found.lens, cl, n_live, n, final, prev_std, accepted)
        starts, lens = _compact(starts, accepted), _compact(lens, accepted)
    bad_sum = found.bad_sum
    del found, vs  # from here on only the accepted frames matter: free the rest early

    lattice = _back_to_back(starts, lens)
    words = _words(buf, starts, lens, lattice)
    if lattice:
        s0 = int(starts[0]) + 1
        types = buf[s0 : s0 + starts.shape[0] * STD_LEN : STD_LEN].copy()
    else:
        types = buf[starts + 1]

    bad_pos = bad_sum[bad_sum < cut]
    if bad_pos.size and starts.size:
        k = np.maximum(np.searchsorted(starts, bad_pos, side="right") - 1, 0)
        covered = (starts[k] <= bad_pos) & (bad_pos < starts[k] + lens[k])
        bad_pos = bad_pos[~covered]
    # The arrays of ``_find`` belong to this scan alone, so the starts (a slice or a copy
    # of them) can become the stream offsets in place: one large array fewer.
    starts += base
    return ScanResult(starts, types, words, cut, int(bad_pos.size))


_MAX_MOVES = 64  # dropped entries up to which _compact moves slices rather than gathering


def _compact(a: NDArray[_T], keep: NDArray[np.bool_]) -> NDArray[_T]:
    """``a[keep]``, moved down within ``a`` itself when only a few entries go.

    ``a`` is spent afterwards. A read's candidates are typically all kept but a handful of
    lookalikes inside payloads, so this spares a second copy of the read's largest array.
    """
    if a.shape[0] <= _BLOCK:
        return a[keep]  # small: one gather is quicker, and no large copy to spare
    drop = np.flatnonzero(~keep).tolist()
    if len(drop) > _MAX_MOVES:
        return a[keep]
    if not drop:
        return a
    w = drop[0]  # entries before the first dropped one stay where they are
    for lo, hi in zip(drop, [*drop[1:], int(a.shape[0])], strict=True):
        # The stretch between two dropped entries slides down over the gap (numpy handles
        # the overlap of the two slices).
        a[w : w + hi - lo - 1] = a[lo + 1 : hi]
        w += hi - lo - 1
    return a[:w]


def _back_to_back(starts: NDArray[np.int64], lens: NDArray[np.uint8]) -> bool:
    """Whether the accepted frames are two or more standard frames back to back."""
    n = int(starts.shape[0])
    # Accepted frames never overlap and are at least STD_LEN long, so frames (n - 1) * 11
    # bytes apart from first to last are back to back, and all but the last are standard.
    return n > 1 and int(starts[-1] - starts[0]) == (n - 1) * STD_LEN and int(lens[-1]) == STD_LEN


def _words(
    buf: NDArray[np.uint8], starts: NDArray[np.int64], lens: NDArray[np.uint8], lattice: bool
) -> NDArray[np.int16]:
    """(N, 9) int16 payload words of the accepted frames (standard frames fill 4).

    ``lattice``: the frames are standard ones back to back (``_back_to_back``).
    """
    n = int(starts.shape[0])
    if lattice:
        # Column-major, so the five columns a standard frame leaves at zero are whole pages
        # of a fresh zeroed allocation that nothing touches (page faults are the dearest
        # part of a large read); the used ones are one strided copy from the stream.
        col_major: NDArray[np.int16] = np.zeros((n, N_WORDS), dtype=np.int16, order="F")
        col_major[:, :4] = np.ndarray(
            shape=(n, 4), dtype="<i2", buffer=buf, offset=int(starts[0]) + 2,
            strides=(STD_LEN, 2),
        )
        return col_major
    words: NDArray[np.int16] = np.zeros((n, N_WORDS), dtype=np.int16)
    # A standard payload (4 words) is one 8-byte store at the start of its 18-byte row.
    dst = np.ndarray(shape=(n,), dtype="<u8", buffer=words, strides=(2 * N_WORDS,))
    is_std = lens == STD_LEN
    payload = _strided(buf, "<u8", 2, STD_LEN)
    if is_std.all():
        dst[:] = payload[starts].view(np.uint64)
    else:
        dst[is_std] = payload[starts[is_std]].view(np.uint64)
        rp = _strided(buf, f"V{PKT_LEN - 2}", 2, PKT_LEN)[starts[~is_std]]
        words[~is_std] = rp.view("<i2").reshape(-1, N_WORDS)
    return words


def _resolve_clusters(
    vs: NDArray[np.int64],
    lens: NDArray[np.uint8],
    cl: _Clusters,
    n_live: int,
    n: int,
    final: bool,
    prev_std: bool | None,
    accepted: NDArray[np.bool_],
) -> None:
    """Pick frames among overlapping valid candidates (rare: corrupted data only).

    Preference, strongest first: the framing of the last accepted frame (a device sends
    one framing), anchored (ends where another valid frame starts), checksummed, earlier.
    ``accepted`` (over the ``n_live`` candidates before the cut) holds the lone frames on
    entry and gets the picks.
    """
    in_todo = cl.multi[cl.idx] & (cl.idx < n_live)
    idx_all = cl.idx[in_todo]
    if not idx_all.size:
        return
    e = vs[idx_all] + lens[idx_all]
    k = np.minimum(np.searchsorted(vs, e), vs.shape[0] - 1)
    anchored = ((vs[k] == e) | (final & (e == n))).tolist()
    checked = lens[idx_all] == STD_LEN
    chk = dict(zip(idx_all.tolist(), checked.tolist(), strict=True))
    end = dict(zip(idx_all.tolist(), e.tolist(), strict=True))
    cluster_of = np.cumsum(cl.first)[in_todo]
    last_cluster_pick = -1
    bounds = np.flatnonzero(np.diff(cluster_of)) + 1
    for sel_arr in np.split(np.arange(idx_all.shape[0]), bounds):
        sel = sel_arr.tolist()
        idx = idx_all[sel_arr].tolist()
        # Picks of earlier clusters are <= last_cluster_pick, so seeing them is harmless.
        before = max(_last_true_before(accepted, idx[0]), last_cluster_pick)
        framing = (int(lens[before]) == STD_LEN) if before >= 0 else prev_std
        score = {
            i: 4 * (chk[i] == framing) + 2 * anchored[m] + chk[i]
            for i, m in zip(idx, sel, strict=True)
        }
        claimed = -1
        for j, i in enumerate(idx):
            if vs[i] < claimed:
                continue
            rivals = [q for q in idx[j + 1 :] if vs[q] < end[i]]
            if any(score[q] > score[i] for q in rivals):
                continue  # advance: a better frame starts inside this one
            accepted[i] = True
            claimed = end[i]
            last_cluster_pick = i
