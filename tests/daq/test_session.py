"""Session file: round trips through real MCAP files, cut files, bad files, trials."""

from __future__ import annotations

import random
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import Writer

from daq.session import SessionFileError, SessionWriter, build_trials, open_session
from daq.session.recover import recover
from daq.stream import PLACEMENTS, Event, Health, RawChunk, SampleBatch, StreamItem

RATE_HZ = 1600.0
DT_NS = 625_000  # 1 / 1600 Hz
BATCH = 32  # 20 ms


def make_stream(seconds: float, *, seed: int = 0, t0_ns: int = 0) -> list[StreamItem]:
    """A deterministic 4-sensor stream: raw, batches of ax/ay/az, a health per second."""
    rng = np.random.default_rng(seed)
    items: list[StreamItem] = []
    n_batches = round(seconds * RATE_HZ / BATCH)
    for b in range(n_batches):
        first = b * BATCH
        t = t0_ns + np.arange(first, first + BATCH, dtype=np.int64) * DT_NS
        for p in PLACEMENTS:
            raw = rng.integers(0, 256, 11 * BATCH, dtype=np.uint8).tobytes()
            items.append(RawChunk(p, int(t[-1]) + 1000, raw))
            cols = {c: rng.standard_normal(BATCH).astype(np.float32) for c in ("ax", "ay", "az")}
            items.append(SampleBatch(p, first, t, cols))
        if (b + 1) % 50 == 0:
            for i, p in enumerate(PLACEMENTS):
                items.append(Health(p, int(t[-1]), RATE_HZ, 1599.5, first + BATCH, i, 2 * i, 0,
                                    True, 3.9 if i == 0 else None, "ok" if i else ""))
    return items


def trial_events(tid: str, t0: int, *, outcome: str | None = "completed", message: str = "",
                 extra: dict[str, object] | None = None) -> list[Event]:
    """prompt, settle, hold_start, hold_end (+ trial_end unless outcome is None), 1 s apart."""
    common = {"trial_id": tid, "posture": "a1", "frequency_hz": 2.5, "repeat": 1}
    kinds = ["prompt", "settle", "hold_start", "hold_end"]
    evs = [Event(t0 + i * 10**9, k, extra=dict(extra or {}), **common)  # type: ignore[arg-type]
           for i, k in enumerate(kinds)]
    if outcome is not None:
        evs.append(Event(t0 + 4 * 10**9, "trial_end", outcome=outcome, message=message,
                         **common))  # type: ignore[arg-type]
    return evs


def write(path: Path, items: list[StreamItem], **kw: object) -> None:
    with SessionWriter(path, **kw) as w:  # type: ignore[arg-type]
        w.add_metadata("session", {"id": "S01", "operator": "op"})
        w.add_metadata("subject", {"id": "P07", "mass_kg": 71.5})
        w.add_attachment("protocol.toml", "application/toml", b"name = 'demo'\n")
        for item in items:
            w(item)


def by_type(items: list[StreamItem], cls: type) -> list[StreamItem]:
    return [i for i in items if isinstance(i, cls)]


def test_round_trip_every_item_type(tmp_path: Path) -> None:
    events = trial_events("a1-2.5-r1", 10**8)
    items = [*make_stream(3.0), *events]
    path = tmp_path / "s.mcap"
    write(path, items)
    s = open_session(path)
    assert not s.truncated
    assert s.metadata["subject"] == {"id": "P07", "mass_kg": "71.5"}
    assert s.attachments["protocol.toml"] == b"name = 'demo'\n"
    assert s.placements == list(PLACEMENTS)
    assert s.events == events
    assert s.health == by_type(items, Health)
    for p in PLACEMENTS:
        batches = [b for b in by_type(items, SampleBatch) if b.placement == p]  # type: ignore[union-attr]
        table = s.samples(p)
        np.testing.assert_array_equal(table.t_ns, np.concatenate([b.t_ns for b in batches]))  # type: ignore[union-attr]
        for c in ("ax", "ay", "az"):
            want = np.concatenate([b.columns[c] for b in batches])  # type: ignore[union-attr]
            np.testing.assert_array_equal(table.columns[c], want)
        assert table.columns["ax"].dtype == np.float32
        np.testing.assert_array_equal(table.index, np.arange(len(table)))
        assert list(s.raw(p)) == [r for r in by_type(items, RawChunk) if r.placement == p]  # type: ignore[union-attr]
        assert s.sensor_stats[p].lost_samples == 0
    df = s.samples("seat").to_pandas()
    assert list(df.columns) == ["t_ns", "index", "ax", "ay", "az"]


def test_file_is_a_standard_mcap_with_foxglove_json_channels(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    write(path, [*make_stream(2.0), *trial_events("t1", 0)])
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: c.message_encoding for c in summary.channels.values()}
        assert topics["/events"] == "json"
        assert topics["/health"] == "json"
        assert topics["/preview/seat"] == "json"
        assert {summary.schemas[c.schema_id].encoding for c in summary.channels.values()
                if c.message_encoding == "json"} == {"jsonschema"}
        times = [m.log_time for _s, c, m in reader.iter_messages(topics=["/preview/seat"])]
    rate = (len(times) - 1) / ((times[-1] - times[0]) / 1e9)
    assert 45 <= rate <= 105


def _mcap_view(path: Path) -> tuple[object, ...]:
    """What mcap's own seeking reader makes of a file: messages per topic, statistics."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None
        msgs = sorted((c.topic, m.sequence, m.log_time, m.publish_time, m.data)
                      for _s, c, m in reader.iter_messages())
        st = summary.statistics
        counts = {summary.channels[c].topic: n for c, n in st.channel_message_counts.items()}
        return (msgs, st.message_count, st.message_start_time, st.message_end_time, counts,
                sum(ci.message_index_length > 0 for ci in summary.chunk_indexes) == st.chunk_count)


def test_mcap_own_readers_read_every_message_with_every_crc_checked(tmp_path: Path) -> None:
    # The writer builds its records itself (public mcap record classes, its own chunks):
    # mcap's seeking reader, CRCs validated, and its streaming reader must see exactly the
    # messages our reader sees, with statistics and a data section CRC that check.
    items = [*make_stream(2.5), *trial_events("t1", 0)]
    path = tmp_path / "s.mcap"
    write(path, items)
    msgs, n, start, end, counts, indexed = _mcap_view(path)
    s = open_session(path)
    assert s.indexed
    assert not s.damaged
    ours = sorted((m.topic, m.sequence, m.log_time, m.publish_time, bytes(m.data))
                  for m in s.messages())
    assert ours == msgs
    assert n == len(ours)
    assert (start, end) == (min(m[2] for m in ours), max(m[2] for m in ours))
    assert counts == {t: sum(1 for m in ours if m[0] == t) for t in {m[0] for m in ours}}
    assert indexed
    with open(path, "rb") as f:
        streamed = [(c.topic, m.sequence) for _s, c, m in
                    NonSeekingReader(f, validate_crcs=True).iter_messages()]
    assert sorted(streamed) == sorted((m[0], m[1]) for m in ours)
    data = path.read_bytes()
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    (crc,) = struct.unpack_from("<I", data, summary_start - 4)
    assert crc == zlib.crc32(data[: summary_start - 13]) != 0  # the data section CRC


def test_chunk_reaches_disk_every_second_of_session_time(tmp_path: Path) -> None:
    # mcap only writes a chunk when it closes; the writer must force one out each second.
    path = tmp_path / "live.mcap"
    w = SessionWriter(path)
    readable_s = []
    others: list[tuple[float, float]] = []
    for item in make_stream(5.0):
        w(item)
        if not isinstance(item, SampleBatch) or item.first_index % 96:
            continue
        if item.placement == "plate":
            s = open_session(path)
            got = s.samples("seat")
            sent_s = (int(item.t_ns[-1]) + DT_NS) / 1e9
            readable_s.append(sent_s - len(got) / RATE_HZ)
            # every group: raw bytes, and health (events, metadata copies share its chunks)
            raw_s = max((r.t_host_ns for r in s.raw("seat")), default=0) / 1e9
            health_s = max((h.t_ns for h in s.health), default=0) / 1e9
            others.append((sent_s - raw_s, sent_s - health_s))
    w.close()
    assert max(readable_s) <= 1.05  # never more than ~1 s (+ one batch) not yet on disk
    assert min(readable_s) < 0.1  # and a chunk did close just now at some point
    assert max(r for r, _h in others) <= 1.05
    assert max(h for _r, h in others[2:]) <= 2.05  # health comes once a second


def _reference_count(path: Path, topic: str) -> int:
    """Messages on ``topic`` that mcap's own NonSeekingReader reads from a cut file."""
    n = 0
    with open(path, "rb") as f:
        try:
            for _s, _c, _m in NonSeekingReader(f).iter_messages(topics=[topic],
                                                                   log_time_order=False):
                n += 1
        except (McapError, EOFError, ValueError, struct.error):
            pass
    return n


def test_file_cut_anywhere_reads_up_to_last_complete_chunk(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    items = [*make_stream(6.0), *trial_events("t1", 0)]
    write(full, items)
    data = full.read_bytes()
    complete = open_session(full).samples("forehead")
    rng = random.Random(4)
    cuts = sorted(rng.randrange(200, len(data) - 1) for _ in range(25))
    cuts += [len(data) - 1, len(data) - 9]
    seen_partial = False
    for cut in cuts:
        part = tmp_path / "cut.mcap"
        part.write_bytes(data[:cut])
        s = open_session(part)
        assert s.truncated, cut
        table = s.samples("forehead")
        np.testing.assert_array_equal(table.t_ns, complete.t_ns[: len(table)])
        assert len(table) // BATCH == _reference_count(part, "/samples/forehead"), cut
        assert s.metadata["subject"]["id"] == "P07"
        seen_partial |= 0 < len(table) < len(complete)
    assert seen_partial


def test_recover_rewrites_a_cut_file_as_a_complete_one(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    write(full, [*make_stream(4.0), *trial_events("t1", 0)])
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    damaged = open_session(cut)
    fixed = tmp_path / "fixed.mcap"
    result = recover(cut, fixed)
    assert result.was_truncated
    s = open_session(fixed)
    assert not s.truncated
    with open(fixed, "rb") as f:
        assert make_reader(f).get_summary() is not None  # mcap's seeking reader accepts it
    for p in PLACEMENTS:
        np.testing.assert_array_equal(s.samples(p).t_ns, damaged.samples(p).t_ns)
    assert s.events == damaged.events
    recovered = s.metadata.pop("recovered")
    assert recovered["from"] == str(cut)
    assert recovered["truncated"] == "True"
    assert s.metadata == damaged.metadata
    assert s.attachments == damaged.attachments


def test_bad_files_raise_session_file_error(tmp_path: Path) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("hello, this is not MCAP at all\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="some-other-recorder")
        w.finish()  # type: ignore[no-untyped-call]
    for path, words in [(text, "not an MCAP"), (empty, "too short"),
                        (other, "some-other-recorder"), (tmp_path / "nope.mcap", "cannot read")]:
        with pytest.raises(SessionFileError, match=words):
            open_session(path)


def test_trials_statuses_redo_and_truncation() -> None:
    evs = trial_events("t1", 0)
    evs += trial_events("t2", 10 * 10**9, outcome="invalid", message="seat sensor stalled")
    evs += trial_events("t2", 20 * 10**9, extra={"redo": True})
    evs += [Event(30 * 10**9, "trial_end", "t3", "a2", 3.0, 1, "skipped", "subject unwell")]
    evs += trial_events("t4", 40 * 10**9, outcome=None)
    trials = build_trials(evs, truncated=True)
    got = [(r.trial_id, r.status, r.reason, r.attempt) for r in trials]
    assert got == [("t1", "completed", "", 1), ("t2", "invalid", "seat sensor stalled", 1),
                   ("t2", "completed", "", 2), ("t3", "skipped", "subject unwell", 1),
                   ("t4", "aborted", "file truncated", 1)]
    assert trials[2].extra == {"redo": True}
    t1 = trials[0]
    assert (t1.start_ns, t1.hold_start_ns, t1.hold_end_ns, t1.end_ns) == (0, 2e9, 3e9, 4e9)
    assert build_trials(evs, truncated=False)[-1].reason == "no trial_end recorded"


def test_copy_trials_for_resume_gives_one_file_without_duplicates(tmp_path: Path) -> None:
    old = tmp_path / "old.mcap"
    items: list[StreamItem] = list(make_stream(16.0))
    items += trial_events("t1", 0)
    items += trial_events("t2", 5 * 10**9, outcome="invalid", message="stall")
    items += trial_events("t2", 10 * 10**9, extra={"redo": True})
    items += trial_events("t3", 15 * 10**9, outcome=None)  # cut by the crash
    items.sort(key=lambda i: i.t_host_ns if isinstance(i, RawChunk) else
               (int(i.t_ns[0]) if isinstance(i, SampleBatch) else i.t_ns))
    write(old, items)
    new = tmp_path / "new.mcap"
    with SessionWriter(new) as w:
        copied = w.copy_trials_from(open_session(old), ["t1", "t2"])
        assert copied.windows == [(0, 4 * 10**9), (10 * 10**9, 14 * 10**9)]
        assert copied.trial_ids == ["t1", "t2"]
        end = copied.end_ns
        assert 14 * 10**9 <= end < 14 * 10**9 + BATCH * DT_NS
        for ev in trial_events("t3", end + 10**9):
            w(ev)
    s = open_session(new)
    got = [(r.trial_id, r.status, r.attempt) for r in s.trials()]
    assert got == [("t1", "completed", 1), ("t2", "completed", 1), ("t3", "completed", 1)]
    t = s.samples("seat").t_ns
    assert t.min() >= 0
    assert t.max() < 14 * 10**9 + BATCH * DT_NS
    # the invalid attempt is not copied
    assert not np.any((t > 4 * 10**9 + BATCH * DT_NS) & (t < 10 * 10**9))
    assert np.all(np.diff(t) > 0)
    # the rest between the two copied trials was not copied: not lost, not in the rate
    st = s.sensor_stats["seat"]
    assert st.lost_samples == 0
    assert st.damaged_samples == 0
    assert st.not_copied_samples == round(6 * RATE_HZ) - BATCH
    assert st.delivered_hz == pytest.approx(RATE_HZ, rel=1e-3)
    assert s.losses == []
    assert s.metadata["resume"]["trials"] == "t1,t2"


def test_version_1_sample_batches_with_absolute_times_are_still_read(tmp_path: Path) -> None:
    # Format 1 stored absolute int64 times ("WSB1"); format 2 stores differences ("WSB2").
    t1 = np.arange(40, dtype=np.int64) * DT_NS + 5_000_000_000
    ax = np.linspace(-1, 1, 40, dtype=np.float32)
    names = b"ax"
    head = struct.pack("<4sqIHH", b"WSB1", 0, 40, 1, len(names) + 4)
    v1 = head + names + b"\0" * 4 + t1.astype("<i8").tobytes() + ax.tobytes()
    t2 = t1 + 40 * DT_NS
    path = tmp_path / "mixed.mcap"
    with SessionWriter(path) as w:
        w.add_encoded("/samples/seat", int(t1[0]), int(t1[-1]), v1)
        w(SampleBatch("seat", 40, t2, {"ax": ax[::-1].copy()}))
    table = open_session(path).samples("seat")
    np.testing.assert_array_equal(table.t_ns, np.concatenate([t1, t2]))
    np.testing.assert_array_equal(table.columns["ax"], np.concatenate([ax, ax[::-1]]))
    np.testing.assert_array_equal(table.index, np.arange(80))


def test_damaged_raw_chunk_costs_that_chunk_only_and_is_reported(tmp_path: Path) -> None:
    # The data section CRC tells at once that a byte changed; the scan checks every chunk,
    # skips the damaged one and keeps everything else, and says what was lost where.
    path = tmp_path / "s.mcap"
    items = make_stream(3.0)
    write(path, items)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    raw_ids = {c.id for c in summary.channels.values() if c.topic.startswith("/raw/")}
    bulk = [ci for ci in summary.chunk_indexes if set(ci.message_index_offsets) & raw_ids]
    assert len(bulk) >= 3
    victim = bulk[1]
    data = bytearray(path.read_bytes())
    data[victim.chunk_start_offset + victim.chunk_length - 20] ^= 0xFF
    path.write_bytes(bytes(data))
    s = open_session(path)
    assert s.damaged
    assert not s.truncated
    assert not s.indexed
    assert [(d.start, d.end) for d in s.damages] == [
        (victim.chunk_start_offset, victim.chunk_start_offset + victim.chunk_length
         + victim.message_index_length)]
    assert s.damages[0].topics == tuple(sorted(f"/raw/{p}" for p in PLACEMENTS))
    assert "chunk skipped" in s.damage
    assert len(s.samples("seat")) == round(3.0 * RATE_HZ)
    sent = [r for r in by_type(items, RawChunk) if r.placement == "seat"]
    got = list(s.raw("seat"))
    lost = [x for x in s.losses if x.topic == "/raw/seat"]
    assert len(lost) == 1
    assert len(got) + lost[0].messages == len(sent)
    assert lost[0].after_ns is not None
    assert lost[0].before_ns is not None
    assert got == [r for r in sent if not lost[0].after_ns < r.t_host_ns < lost[0].before_ns]
    assert {x.topic for x in s.losses} == {f"/raw/{p}" for p in PLACEMENTS}
    assert [t.status for t in s.trials()] == []


def _two_column_sets(path: Path, first: tuple[str, ...], second: tuple[str, ...]) -> Path:
    """A seat record of two 32-sample batches: ``first``'s columns hold 0, 1, 2…, then
    ``second``'s hold 10, 11, 12…."""
    t = np.arange(64, dtype=np.int64) * DT_NS
    with SessionWriter(path) as w:
        for k, (cols, base) in enumerate(((first, 0), (second, 10))):
            values = {c: np.full(32, base + i, dtype=np.float32) for i, c in enumerate(cols)}
            w(SampleBatch("seat", 32 * k, t[32 * k:32 * (k + 1)], values))
    return path


def test_batches_with_other_columns_of_the_same_width_are_not_mixed_up(tmp_path: Path) -> None:
    path = _two_column_sets(tmp_path / "cols.mcap", ("ax", "ay", "az"), ("wx", "wy", "wz"))
    cols = open_session(path).samples("seat").columns
    np.testing.assert_array_equal(cols["ax"][:32], 0)
    assert np.isnan(cols["ax"][32:]).all()
    np.testing.assert_array_equal(cols["wz"][32:], 12)
    assert np.isnan(cols["wz"][:32]).all()


def test_samples_of_some_columns_are_those_columns_of_the_whole_table(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    write(path, make_stream(3.0))
    s = open_session(path)
    full = s.samples("seat")
    some = s.samples("seat", columns=("az", "ax", "not_recorded"))
    assert list(some.columns) == ["ax", "az"]  # in the file's order; absent ones left out
    np.testing.assert_array_equal(some.t_ns, full.t_ns)
    for c in ("ax", "az"):
        np.testing.assert_array_equal(some.columns[c], full.columns[c])
    spans = [(1_000_000_000, 2_000_000_000)]
    np.testing.assert_array_equal(s.samples("seat", spans=spans, columns=["ay"]).columns["ay"],
                                  s.samples("seat", spans=spans).columns["ay"])


def test_mixed_column_sets_give_the_columns_asked_for(tmp_path: Path) -> None:
    path = _two_column_sets(tmp_path / "cols.mcap", ("ax", "ay", "az"), ("ax", "wy", "wz"))
    cols = open_session(path).samples("seat", columns=("ax", "wz")).columns
    assert list(cols) == ["ax", "wz"]
    np.testing.assert_array_equal(cols["ax"], [0] * 32 + [10] * 32)
    assert np.isnan(cols["wz"][:32]).all()
    np.testing.assert_array_equal(cols["wz"][32:], 12)


def test_samples_of_spans_read_only_the_batches_that_overlap_them(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    write(path, make_stream(6.0))
    s = open_session(path)
    full = s.samples("seat")
    spans = [(4_000_000_000, 4_500_000_000), (1_000_000_000, 2_000_000_000)]
    part = s.samples("seat", spans=spans)
    assert 0.2 * len(full) < len(part) < 0.4 * len(full)
    keep = np.isin(full.t_ns, part.t_ns)
    np.testing.assert_array_equal(full.columns["az"][keep], part.columns["az"])
    np.testing.assert_array_equal(full.index[keep], part.index)
    for a, b in spans:  # every sample of a span is there, and whole batches only
        inside = (full.t_ns >= a) & (full.t_ns <= b)
        assert keep[inside].all()
    assert (np.diff(np.flatnonzero(keep)) > 0).all()
    assert len(s.samples("seat", spans=[(10**12, 2 * 10**12)])) == 0
