"""WIT decoder: framing, resync, streaming, scaling, counters."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daq.wit import decoder as wdecoder
from daq.wit import scan as wscan
from daq.wit.decoder import Decoder, framing_of
from daq.wit.frames import (
    Frames,
    encode_packet61,
    encode_reply5f,
    encode_reply71,
    encode_standard,
)

STD_TYPES = [*range(0x50, 0x5B), 0x5F]


def frame_std(type_code: int, words: tuple[int, ...]) -> bytes:
    """Reference encoder written from the spec with struct, independent of the codec."""
    body = bytes((0x55, type_code)) + struct.pack("<4h", *words)
    return body + bytes((sum(body) & 0xFF,))


def frame_pkt(words: tuple[int, ...]) -> bytes:
    return b"\x55\x61" + struct.pack("<9h", *words)


def decode_all(chunks: list[bytes], dec: Decoder | None = None) -> tuple[Frames, Decoder]:
    dec = dec or Decoder()
    parts = [dec.feed(c).frames for c in chunks]
    parts.append(dec.flush().frames)
    return Frames.concat(parts), dec


i16 = st.integers(-32768, 32767)
std_frames = st.tuples(st.sampled_from(STD_TYPES), st.tuples(i16, i16, i16, i16))
# |pitch| <= 90 deg is the one range check a 0x61 packet must pass.
pkt_words = st.tuples(*([i16] * 7), st.integers(-16384, 16384), i16)


# ---------------------------------------------------------------- encoders against the spec


def test_encoders_match_reference_bytes() -> None:
    assert encode_standard(0x51, [[1, -2, 3, 2500]]) == frame_std(0x51, (1, -2, 3, 2500))
    assert encode_packet61([list(range(-4, 5))]) == frame_pkt(tuple(range(-4, 5)))
    # 0x51 with all-zero data: sum = 0x55 + 0x51 = 0xA6
    assert encode_standard(0x51, [[0, 0, 0, 0]]) == bytes.fromhex("5551" + "00" * 8 + "a6")
    assert encode_reply71(0x03, [1, 2, 3, 4, 5, 6, 7, 8]) == bytes.fromhex(
        "55710300" + "0100020003000400050006000700" + "0800"
    )
    assert encode_reply5f(0x03, [0x0B, 0, 0xFFFF, 2]) == frame_std(0x5F, (0x0B, 0, -1, 2))


def test_encode_standard_rejects_unknown_type() -> None:
    with pytest.raises(ValueError, match="not a standard frame type"):
        encode_standard(0x61, [[0, 0, 0, 0]])


# ---------------------------------------------------------------- scaling (hand-computed)


def test_acc_temp_scaling() -> None:
    # 16384/32768*16 = 8 g; -2048 -> -1 g; 1000 -> 0.48828125 g; 2512/100 = 25.12 degC
    out = Decoder().feed(frame_std(0x51, (16384, -2048, 1000, 2512)))
    assert out.samples["ax"][0] == pytest.approx(8.0)
    assert out.samples["ay"][0] == pytest.approx(-1.0)
    assert out.samples["az"][0] == pytest.approx(0.48828125)
    assert out.samples["temp_c"][0] == pytest.approx(25.12)


def test_gyro_scaling_default_and_setting() -> None:
    data = frame_std(0x52, (8192, -16384, 1, 0)) + frame_std(0x51, (0, 0, 2048, 0))
    # 8192/32768*2000 = 500 deg/s; -16384 -> -1000; 1 -> 0.06103515625
    s = Decoder().feed(data).samples
    assert s["wx"][0] == pytest.approx(500.0)
    assert s["wy"][0] == pytest.approx(-1000.0)
    assert s["wz"][0] == pytest.approx(0.06103515625)
    s4 = Decoder(gyro_full_scale_dps=4000.0).feed(data).samples
    assert s4["wx"][0] == pytest.approx(1000.0)


def test_angle_and_quaternion_scaling() -> None:
    data = frame_std(0x53, (16384, -8192, 32767, 7)) + frame_std(0x59, (32767, -16384, 0, 8192))
    t = Decoder().feed(data).frames.to_pandas()
    # 16384/32768*180 = 90; -8192 -> -45; 32767 -> 179.994506...
    assert t.loc[0, "roll"] == pytest.approx(90.0)
    assert t.loc[0, "pitch"] == pytest.approx(-45.0)
    assert t.loc[0, "yaw"] == pytest.approx(180.0 * 32767 / 32768)
    assert t.loc[1, "q0"] == pytest.approx(32767 / 32768)
    assert t.loc[1, "q1"] == pytest.approx(-0.5)
    assert t.loc[1, "q3"] == pytest.approx(0.25)
    assert list(t["type"]) == ["0x53", "0x59"]


def test_packet61_scaling() -> None:
    s = Decoder().feed(frame_pkt((2048, 0, -4096, 16384, 0, 0, 0, 16384, -16384))).samples
    assert (s["ax"][0], s["az"][0]) == (pytest.approx(1.0), pytest.approx(-2.0))
    assert s["wx"][0] == pytest.approx(1000.0)
    assert (s["pitch"][0], s["yaw"][0]) == (pytest.approx(90.0), pytest.approx(-90.0))
    assert "temp_c" not in s  # a packet stream carries no temperature


def test_time_pressure_and_gps_frames() -> None:
    # 0x50: 24-05-17 13:45:30.250 as bytes YY MM DD hh mm ss msL msH
    t50 = bytes((0x55, 0x50, 24, 5, 17, 13, 45, 30, 250, 0))
    t50 += bytes((sum(t50) & 0xFF,))
    p56 = bytes((0x55, 0x56)) + struct.pack("<ii", 101325, -1234)
    p56 += bytes((sum(p56) & 0xFF,))
    # 0x57: 113 deg 30.5 min E = 11330.50000 -> 1133050000; deg = 113 + 30.5/60
    p57 = bytes((0x55, 0x57)) + struct.pack("<ii", 1133050000, 223000000)
    p57 += bytes((sum(p57) & 0xFF,))
    t = Decoder().feed(t50 + p56 + p57).frames.to_pandas()
    assert tuple(t.loc[0, ["year", "month", "day", "hour", "minute", "second", "ms"]]) == (
        2024, 5, 17, 13, 45, 30, 250,
    )
    assert t.loc[1, "pressure_pa"] == 101325
    assert t.loc[1, "height_m"] == pytest.approx(-12.34)
    assert t.loc[2, "lon_deg"] == pytest.approx(113 + 30.5 / 60)
    assert t.loc[2, "lat_deg"] == pytest.approx(22 + 30.0 / 60)


# ---------------------------------------------------------------- samples


def test_samples_fill_from_latest_frames_across_feeds() -> None:
    dec = Decoder()
    first = dec.feed(frame_std(0x51, (2048, 0, 0, 2000)))
    assert np.isnan(first.samples.get("wx", np.array([np.nan]))[0])
    dec.feed(frame_std(0x52, (16384, 0, 0, 0)) + frame_std(0x53, (0, 0, 16384, 0)))
    out = dec.feed(frame_std(0x51, (4096, 0, 0, 2100)) + frame_std(0x51, (0, 0, 0, 2200)))
    assert out.n_samples == 2
    assert list(out.samples["wx"]) == [1000.0, 1000.0]  # carried over from the earlier feed
    assert list(out.samples["yaw"]) == [90.0, 90.0]
    assert out.samples["ax"][0] == pytest.approx(2.0)
    assert out.samples["temp_c"].tolist() == pytest.approx([21.0, 22.0])
    assert all(v.dtype == np.float32 for v in out.samples.values())


def test_replies() -> None:
    dec = Decoder()
    dec.expect_read(0x03)
    out = dec.feed(encode_reply5f(0x03, [0x0B, 0x09, 0, 0]) + encode_reply71(0x7F, range(8)))
    assert [(r.first_register, r.values) for r in out.replies] == [
        (0x03, (0x0B, 0x09, 0, 0)),
        (0x7F, tuple(range(8))),
    ]
    assert out.n_samples == 0


# ---------------------------------------------------------------- resync and counters


def test_bad_checksum_advances_one_byte() -> None:
    good = frame_std(0x51, (1, 2, 3, 4))
    bad = bytearray(frame_std(0x51, (5, 6, 7, 8)))
    bad[10] ^= 0xFF
    # The bad frame hides a real frame starting inside it: dropping 11 bytes would lose it.
    data = bytes(bad[:3]) + good + frame_std(0x52, (9, 9, 9, 9))
    frames, dec = decode_all([data])
    assert frames.offset.tolist() == [3, 14]
    assert dec.stats.bytes_skipped == 3
    assert dec.stats.frames_by_type == {0x51: 1, 0x52: 1}
    frames, dec = decode_all([bytes(bad) + good])
    assert frames.offset.tolist() == [11]
    assert dec.stats.checksum_errors == 1
    assert dec.stats.bytes_skipped == 11


def test_counters() -> None:
    data = b"\x00\x01" + frame_std(0x51, (0, 0, 0, 0)) + b"\x55" + frame_pkt((0,) * 9) + b"\x55\x51"
    _, dec = decode_all([data[:7], data[7:]])
    assert dec.stats.bytes_seen == len(data)
    assert dec.stats.frames_by_type == {0x51: 1, 0x61: 1}
    assert dec.stats.bytes_skipped == 2 + 1 + 2
    assert dec.stats.as_dict()["by_type"] == {"0x51": 1, "0x61": 1}


def test_framing_detection() -> None:
    rng = np.random.default_rng(1)
    std = encode_standard(0x51, rng.integers(-32768, 32767, (20, 4)))
    pkt = encode_packet61(rng.integers(-16384, 16384, (20, 9)))
    assert framing_of(std) == "standard"
    assert framing_of(pkt) == "packet"
    assert framing_of(bytes(rng.integers(0, 256, 4000, dtype=np.uint8))) is None
    assert framing_of(b"") is None


def test_pitch_out_of_range_packet_rejected() -> None:
    # beyond 91°: misaligned bytes (the documented range is ±90°, with 1° of margin: V18)
    frames, dec = decode_all([frame_pkt((0,) * 7 + (16567, 0))])
    assert len(frames) == 0
    assert dec.stats.bytes_skipped == 20
    frames, dec = decode_all([frame_pkt((0,) * 7 + (16566, 0))])
    assert len(frames) == 1


# ---------------------------------------------------------------- properties


def _same(a: Frames, b: Frames) -> bool:
    return (
        a.offset.tolist() == b.offset.tolist()
        and a.type.tolist() == b.type.tolist()
        and np.array_equal(a.words, b.words)
    )


stream_items = st.lists(
    st.one_of(
        std_frames.map(lambda f: frame_std(*f)),
        pkt_words.map(frame_pkt),
        st.binary(max_size=25),
        st.just(b"\x55"),
        st.just(b"\x55\x51"),
    ),
    max_size=30,
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stream_items, st.lists(st.integers(0, 2000), max_size=12))
def test_any_split_gives_same_frames(items: list[bytes], cuts: list[int]) -> None:
    data = b"".join(items)
    whole, d1 = decode_all([data])
    points = sorted({min(c, len(data)) for c in cuts})
    chunks = [data[a:b] for a, b in zip([0, *points], [*points, len(data)], strict=True)]
    split, d2 = decode_all(chunks)
    assert _same(whole, split)
    assert d1.stats == d2.stats
    assert d1.stats.bytes_seen == len(data)


@settings(max_examples=300, deadline=None)
@given(
    st.booleans(),
    st.lists(st.tuples(std_frames, pkt_words, st.binary(max_size=30)), min_size=1, max_size=15),
    st.lists(st.integers(0, 600), max_size=6),
)
def test_garbage_between_frames_never_loses_an_intact_frame(
    packets: bool, items: list[tuple[tuple[int, tuple[int, ...]], tuple[int, ...], bytes]],
    cuts: list[int],
) -> None:
    data = b""
    expected: list[tuple[int, bytes]] = []
    for std_f, pkt_w, garbage in items:
        data += garbage
        frame = frame_pkt(pkt_w) if packets else frame_std(*std_f)
        expected.append((len(data), frame))
        data += frame
    points = sorted({min(c, len(data)) for c in cuts})
    chunks = [data[a:b] for a, b in zip([0, *points], [*points, len(data)], strict=True)]
    frames, _ = decode_all(chunks)
    got = set(frames.offset.tolist())
    for off, frame in expected:
        assert off in got, f"lost the frame at {off}: {frame.hex()}"
        i = frames.offset.tolist().index(off)
        assert frames.type[i] == frame[1]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=200), max_size=10))
def test_random_bytes_never_raise(chunks: list[bytes]) -> None:
    frames, dec = decode_all(chunks)
    total = sum(map(len, chunks))
    assert dec.stats.bytes_seen == total
    lengths = np.where(np.isin(frames.type, [0x61, 0x71]), 20, 11)
    assert dec.stats.bytes_skipped + int(lengths.sum()) == total
    frames.to_pandas()


def test_long_clean_stream_decodes_exactly() -> None:
    rng = np.random.default_rng(7)
    raw = rng.integers(-32768, 32767, (3000, 3, 4))
    data = b"".join(
        frame_std(0x51 + k, tuple(int(v) for v in raw[i, k])) for i in range(3000) for k in range(3)
    )
    frames, dec = decode_all([data[i : i + 997] for i in range(0, len(data), 997)])
    assert len(frames) == 9000
    assert dec.stats.bytes_skipped == 0
    assert np.array_equal(frames.words[:, :4].reshape(3000, 3, 4), raw.astype(np.int16))


# ---------------------------------------------------------------- fast paths against careful ones


def _tick_stream(seed: int, pattern: list[int], ticks: int, damage: int) -> bytes:
    """``ticks`` repeats of the frame types ``pattern`` with random payloads, then ``damage``
    random byte edits (flips, insertions, deletions)."""
    rng = np.random.default_rng(seed)
    raw = rng.integers(-32768, 32768, (ticks, len(pattern), 4))
    data = bytearray(
        b"".join(frame_std(t, tuple(int(v) for v in raw[i, k]))
                 for i in range(ticks) for k, t in enumerate(pattern))
    )
    for _ in range(damage):
        at = int(rng.integers(0, len(data) + 1))
        kind = int(rng.integers(0, 3))
        if kind == 0 and at < len(data):
            data[at] = int(rng.integers(0, 256))
        elif kind == 1:
            data[at:at] = bytes(rng.integers(0, 256, int(rng.integers(1, 30)), dtype=np.uint8))
        else:
            del data[at : at + int(rng.integers(1, 15))]
    return bytes(data)


tick_patterns = st.lists(st.sampled_from([0x51, 0x52, 0x53, 0x54, 0x59]), min_size=1, max_size=5)


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1), tick_patterns, st.integers(0, 400), st.integers(0, 6))
def test_lattice_search_finds_what_the_careful_search_finds(
    seed: int, pattern: list[int], ticks: int, damage: int
) -> None:
    buf = np.frombuffer(_tick_stream(seed, pattern, ticks, damage), dtype=np.uint8)
    fast = wscan._find(buf)
    careful = wscan._careful(buf, np.flatnonzero(buf == 0x55))
    assert fast.starts.tolist() == careful.starts.tolist()
    assert fast.lens.tolist() == careful.lens.tolist()
    assert fast.bad_sum.tolist() == careful.bad_sum.tolist()


def _decode_samples(chunks: list[bytes], periodic: bool) -> tuple[Frames, dict[str, list[float]]]:
    """Frames and samples of ``chunks``; ``periodic=False`` forces the general sample path."""
    dec = Decoder()
    parts: list[Frames] = []
    cols: dict[str, list[float]] = {}
    with pytest.MonkeyPatch.context() as mp:
        if not periodic:
            mp.setattr(wdecoder, "_acc_lattice", lambda types: None)
        for c in [*chunks, None]:
            out = dec.feed(c) if c is not None else dec.flush()
            parts.append(out.frames)
            for k, v in out.samples.items():
                cols.setdefault(k, []).extend(v.tolist())
    return Frames.concat(parts), cols


@settings(max_examples=150, deadline=None)
@given(
    st.integers(0, 2**32 - 1), tick_patterns, st.integers(0, 300), st.integers(0, 3),
    st.lists(st.integers(0, 20000), max_size=5),
)
def test_periodic_samples_equal_the_general_ones(
    seed: int, pattern: list[int], ticks: int, damage: int, cuts: list[int]
) -> None:
    data = _tick_stream(seed, pattern, ticks, damage)
    points = sorted({min(c, len(data)) for c in cuts})
    chunks = [data[a:b] for a, b in zip([0, *points], [*points, len(data)], strict=True)]
    f_fast, s_fast = _decode_samples(chunks, periodic=True)
    f_ref, s_ref = _decode_samples(chunks, periodic=False)
    assert _same(f_fast, f_ref)
    assert s_fast.keys() == s_ref.keys()
    for k in s_ref:
        np.testing.assert_array_equal(s_fast[k], s_ref[k], err_msg=k)



def _lookalike_stream(seed: int, pattern: list[int], ticks: int, damage: int) -> bytes:
    """Like ``_tick_stream``, but intact frames whose payloads are full of header lookalikes
    (55 61, 55 71, 55 51, 55 5F): valid candidates inside the lattice frames."""
    rng = np.random.default_rng(seed)
    words = np.array([0x6155, 0x7155, 0x5155, 0x5F55, 0x0000, 0x5500, 0x0155], dtype=np.int64)
    raw = rng.choice(words, (ticks, len(pattern), 4)).astype(np.uint16).view(np.int16)
    data = bytearray(
        b"".join(frame_std(t, tuple(int(v) for v in raw[i, k]))
                 for i in range(ticks) for k, t in enumerate(pattern))
    )
    for _ in range(damage):
        at = int(rng.integers(0, len(data) + 1))
        data[at:at] = bytes(rng.integers(0, 256, int(rng.integers(1, 30)), dtype=np.uint8))
    return bytes(data)


def _decode_everything(
    chunks: list[bytes], block: int | None
) -> tuple[Frames, dict[str, list[float]], list[wdecoder.RegisterReply], wdecoder.DecoderStats]:
    """Everything a decoder reports for ``chunks``, with the fast paths at work in blocks of
    ``block`` frames, or (``block=None``) all turned off: no lattice words, types, samples or
    counts, no in-place compaction, and blocks of a handful of frames."""
    dec = Decoder()
    parts: list[Frames] = []
    cols: dict[str, list[float]] = {}
    replies: list[wdecoder.RegisterReply] = []
    with pytest.MonkeyPatch.context() as mp:
        if block is None:
            mp.setattr(wscan, "_back_to_back", lambda starts, lens: False)
            mp.setattr(wdecoder, "_acc_lattice", lambda types: None)
            mp.setattr(wscan, "_MAX_MOVES", -1)
            mp.setattr(wscan, "_BLOCK", 5)
            mp.setattr(wdecoder, "_BLOCK", 5)
        else:
            mp.setattr(wscan, "_BLOCK", block)
            mp.setattr(wdecoder, "_BLOCK", block)
        dec.expect_read(0x03)
        for c in [*chunks, None]:
            out = dec.feed(c) if c is not None else dec.flush()
            parts.append(out.frames)
            replies.extend(out.replies)
            for k, v in out.samples.items():
                cols.setdefault(k, []).extend(v.tolist())
    return Frames.concat(parts), cols, replies, dec.stats


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.lists(st.sampled_from([0x51, 0x52, 0x53, 0x54, 0x59, 0x5F]), min_size=1, max_size=5),
    st.integers(0, 300), st.integers(0, 4), st.booleans(),
    st.lists(st.integers(0, 20000), max_size=5),
    st.sampled_from([7, 64, wscan._BLOCK]),
)
def test_fast_paths_equal_the_general_ones(
    seed: int, pattern: list[int], ticks: int, damage: int, lookalikes: bool, cuts: list[int],
    block: int,
) -> None:
    # Clean lattices (every fast path), damaged ones (some), lattices whose payloads hold
    # valid lookalike candidates (clusters, compaction) and reads split anywhere.
    make = _lookalike_stream if lookalikes else _tick_stream
    data = make(seed, pattern, ticks, damage)
    points = sorted({min(c, len(data)) for c in cuts})
    chunks = [data[a:b] for a, b in zip([0, *points], [*points, len(data)], strict=True)]
    f_fast, s_fast, r_fast, st_fast = _decode_everything(chunks, block)
    f_ref, s_ref, r_ref, st_ref = _decode_everything(chunks, None)
    assert _same(f_fast, f_ref)
    assert s_fast.keys() == s_ref.keys()
    for k in s_ref:
        np.testing.assert_array_equal(s_fast[k], s_ref[k], err_msg=k)
    assert r_fast == r_ref
    assert st_fast == st_ref


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 400), st.lists(st.integers(0, 399), max_size=80))
def test_compact_equals_boolean_indexing(n: int, drops: list[int]) -> None:
    a = np.arange(n, dtype=np.int64) * 7
    keep = np.ones(n, dtype=bool)
    keep[[d for d in drops if d < n]] = False
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(wscan, "_BLOCK", 4)  # arrays this small are otherwise simply gathered
        assert wscan._compact(a.copy(), keep).tolist() == a[keep].tolist()

def test_periodic_samples_carry_the_latest_of_a_type_sent_twice_per_tick() -> None:
    # Ticks of 0x51 0x52 0x52 0x53; the read ends just after a tick's first 0x52, so the
    # gyro carried to the next read is that frame, not the second 0x52 of the tick before.
    ticks = [
        frame_std(0x51, (0, 0, 0, 0)), frame_std(0x52, (1000, 0, 0, 0)),
        frame_std(0x52, (2000, 0, 0, 0)), frame_std(0x53, (0, 0, 0, 0)),
        frame_std(0x51, (0, 0, 0, 0)), frame_std(0x52, (3000, 0, 0, 0)),
    ]
    for periodic in (True, False):
        _, cols = _decode_samples([b"".join(ticks), frame_std(0x51, (0, 0, 0, 0))], periodic)
        # no gyro frame before the first row yet; then the second 0x52 of tick 1; then
        # the first 0x52 of tick 2 (from the earlier read)
        assert np.isnan(cols["wx"][0]), periodic
        assert cols["wx"][1:] == pytest.approx([2000 * 2000 / 32768, 3000 * 2000 / 32768])
