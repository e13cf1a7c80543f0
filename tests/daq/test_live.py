"""Live dashboard: a simulated stream logged to a real .rrd and read back with rerun."""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
import typer

from daq.cli.live import LiveOptions, lockin_estimator, open_dashboard
from daq.live import Dashboard
from daq.live.blueprint import NAMES
from daq.live.card import PlannedTrial
from daq.live.dashboard import ARCHIVE_BATCH_S, TEXT_REFRESH_S
from daq.live.sinks import archive_recording
from daq.stream import PLACEMENTS, Bus, Event, Health, SampleBatch, StreamItem

G = 9.80665
#: mounting of each patch: the unit vector of gravity in sensor axes (deliberately tilted)
TILT = {
    "forehead": np.array([0.3, 0.1, 0.95]),
    "backhead": np.array([-0.2, 0.4, 0.9]),
    "seat": np.array([0.0, 0.0, 1.0]),
    "plate": np.array([0.1, -0.1, 1.0]),
}


@dataclass(frozen=True)
class SynthTrial:
    posture: str
    frequency_hz: float
    repeat: int
    gain_forehead: float
    gain_backhead: float


def synth_stream(
    trials: list[SynthTrial],
    *,
    rate_hz: float = 1600.0,
    batch_s: float = 0.05,
    seat_amp_m_s2: float = 1.5,
    prompt_s: float = 0.5,
    settle_s: float = 2.0,
    hold_s: float = 6.0,
    rest_s: float = 1.0,
    noise_g: float = 0.002,
    seed: int = 0,
    session_end: bool = False,
) -> Iterator[StreamItem]:
    """Batches of four sensors, trial events and health, in time order (session clock from 0);
    prompts carry what the runner's do (instruction, motor frequency, amplitude)."""
    rng = np.random.default_rng(seed)
    events: list[Event] = []
    drive: list[tuple[float, float, SynthTrial]] = []  # (on_s, off_s, trial)
    t0 = 0.5
    for i, tr in enumerate(trials):
        common: dict[str, Any] = dict(trial_id=f"t{i:03d}", posture=tr.posture,
                                      frequency_hz=tr.frequency_hz, repeat=tr.repeat)
        t_settle = t0 + prompt_s
        t_hold = t_settle + settle_s
        t_end = t_hold + hold_s
        events += [
            Event(int(t0 * 1e9), "prompt", extra={
                "duration_s": prompt_s, "instruction": f"Posture {tr.posture}.",
                "motor_hz": tr.frequency_hz, "amplitude_mm": 3.0}, **common),
            Event(int(t_settle * 1e9), "settle", extra={"duration_s": settle_s}, **common),
            Event(int(t_hold * 1e9), "hold_start", extra={"duration_s": hold_s}, **common),
            Event(int(t_end * 1e9), "hold_end", **common),
            Event(int(t_end * 1e9) + 1, "trial_end", outcome="completed", **common),
            Event(int(t_end * 1e9) + 2, "rest", extra={"duration_s": rest_s}, **common),
            Event(int(t_end * 1e9) + 3, "exposure",
                  extra={"vdv_total_m_s175": 1.0 + i, "attempt": 1}),
        ]
        drive.append((t_settle, t_end, tr))
        t0 = t_end + rest_s
    total_s = t0
    events.append(Event(int(total_s * 1e9), "note", message="all done"))
    if session_end:
        events.append(Event(int(total_s * 1e9) + 1, "session_end", outcome="completed"))
    n_batch = round(rate_hz * batch_s)
    n_total = int(total_s / batch_s)
    ev_i = 0
    next_health_s = 1.0
    for b in range(n_total):
        idx = np.arange(b * n_batch, (b + 1) * n_batch)
        t_s = idx / rate_hz
        seat = np.zeros_like(t_s)
        gains = {"forehead": np.zeros_like(t_s), "backhead": np.zeros_like(t_s)}
        for on, off, tr in drive:
            on_mask = (t_s >= on) & (t_s < off)
            if on_mask.any():
                w = 2 * math.pi * tr.frequency_hz * t_s[on_mask]
                seat[on_mask] = seat_amp_m_s2 * np.sin(w)
                gains["forehead"][on_mask] = tr.gain_forehead * seat_amp_m_s2 * np.sin(w - 0.3)
                gains["backhead"][on_mask] = tr.gain_backhead * seat_amp_m_s2 * np.sin(w - 0.6)
        vert = {"seat": seat, "plate": seat, **gains}
        t_ns = np.round(t_s * 1e9).astype(np.int64)
        while ev_i < len(events) and events[ev_i].t_ns <= t_ns[0]:
            yield events[ev_i]
            ev_i += 1
        for p in PLACEMENTS:
            u = TILT[p] / np.linalg.norm(TILT[p])
            acc = np.outer(1.0 + vert[p] / G, u) + rng.normal(0, noise_g, (t_s.size, 3))
            cols = {k: acc[:, j].astype(np.float32) for j, k in enumerate(("ax", "ay", "az"))}
            yield SampleBatch(p, int(idx[0]), t_ns, cols)
        if t_s[-1] >= next_health_s:
            for j, p in enumerate(PLACEMENTS):
                yield Health(p, int(next_health_s * 1e9), rate_hz, rate_hz - j, int(idx[-1]), 0, 0,
                             j, True, battery_v=3.9 if p == "seat" else None)
            next_health_s += 1.0
    yield from events[ev_i:]


TRIALS = [
    SynthTrial("a0", 2.0, 1, 1.40, 0.80),
    SynthTrial("a1", 3.0, 1, 0.90, 1.20),
]
#: the plan of ``TRIALS`` as the dashboard is told it (trial ids as ``synth_stream`` names them)
PLAN = [PlannedTrial(f"t{i:03d}", t.posture, t.frequency_hz, 8.0, 1.0)
        for i, t in enumerate(TRIALS)]
MODEL = {"a0": (np.array([1.0, 2.0, 3.0]), np.array([1.1, 1.5, 1.2]))}


@dataclass(frozen=True)
class Rrd:
    """A recording read back: the rows on the ``time`` timeline and the static rows."""

    timed: pa.Table = field(repr=False)
    static: pa.Table = field(repr=False)

    def column(self, entity: str, component: str) -> tuple[np.ndarray, list[Any]]:
        """Times (s) and values of the rows where ``entity`` has ``component``."""
        col = self.timed.column(f"{entity}:{component}").to_pylist()
        t_ns = self.timed.column("time").cast(pa.int64()).to_pylist()
        rows = [(t, v) for t, v in zip(t_ns, col, strict=True) if v is not None]
        return (np.array([t for t, _ in rows], dtype=np.float64) * 1e-9,
                [v[0] if len(v) == 1 else v for _, v in rows])

    def rows(self, entity: str, component: str) -> tuple[np.ndarray, list[list[Any]]]:
        """Times (s) and the whole value lists of the rows where ``entity`` has
        ``component`` (a batch of one is not unwrapped, as ``column`` does)."""
        col = self.timed.column(f"{entity}:{component}").to_pylist()
        t_ns = self.timed.column("time").cast(pa.int64()).to_pylist()
        rows = [(t, v) for t, v in zip(t_ns, col, strict=True) if v is not None]
        return np.array([t for t, _ in rows], dtype=np.float64) * 1e-9, [v for _, v in rows]

    def static_value(self, entity: str, component: str) -> Any:
        """The static value of ``entity``'s ``component``."""
        return self.static.column(f"{entity}:{component}").to_pylist()[0][0]


def read_rrd(path: Path, contents: str | list[str] | None = None) -> Rrd:
    """Read an .rrd back with rerun's own reader (only the entities ``contents`` names)."""
    store = rr.chunk.RrdReader(path).stream().collect()
    return Rrd(store.reader(index="time", contents=contents).to_arrow_table(),
               store.reader(index=None, contents=contents).to_arrow_table())


def blueprint_origins(path: Path) -> set[str]:
    """The space origins of every view of the blueprint stored in ``path``."""
    reader = rr.chunk.RrdReader(path)
    origins: set[str] = set()
    for entry in reader.blueprints():
        table = reader.stream(store=entry).collect().reader(index="blueprint").to_arrow_table()
        for name in table.column_names:
            if name.endswith("ViewBlueprint:space_origin"):
                origins.update(v[0] for v in table.column(name).to_pylist() if v)
    return origins


def fit_amplitude(x: np.ndarray, t_s: np.ndarray, f_hz: float) -> float:
    """Least-squares sine amplitude, independent of the code under test."""
    w = 2 * math.pi * f_hz * t_s
    design = np.stack([np.cos(w), np.sin(w), np.ones_like(w)], axis=1)
    coef, *_ = np.linalg.lstsq(design, x, rcond=None)
    return float(np.hypot(coef[0], coef[1]))


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Dashboard, Rrd]:
    path = tmp_path_factory.mktemp("live") / "live.rrd"
    dash = open_dashboard(LiveOptions(save=path), postures=["a0", "a1"], curves=MODEL,
                          echo=lambda s: None, plan=PLAN)
    assert dash is not None
    bus = Bus()
    bus.subscribe(dash, name="dashboard")
    for item in synth_stream(TRIALS, session_end=True):
        bus.publish(item)
    dash.close()
    assert bus.warnings == []
    assert dash.warnings == []
    return path, dash, read_rrd(path)


Saved = tuple[Path, Dashboard, Rrd]


def test_four_sensors_logged_as_decimated_vertical_acceleration(saved: Saved) -> None:
    _, dash, rrd = saved
    tr = TRIALS[0]
    hold = (3.0, 9.0)  # trial 0: prompt 0.5, settle 1.0, hold 3.0-9.0 s
    for p in PLACEMENTS:
        t, v = rrd.column(f"/accel/{p}", "Scalars:scalars")
        x = np.asarray(v, dtype=np.float64)
        # ~200 Hz over the ~20 s of data, not the 1.6 kHz input
        assert 180 < len(t) / (t[-1] - t[0]) < 220
        gain = {"forehead": tr.gain_forehead, "backhead": tr.gain_backhead}.get(p, 1.0)
        sel = (t > hold[0] + 0.5) & (t < hold[1])
        # vertical = projection on gravity whatever the tilt of the patch, minus 1 g, in m/s^2
        assert fit_amplitude(x[sel], t[sel], tr.frequency_hz) == pytest.approx(1.5 * gain, rel=0.03)
        assert abs(float(np.mean(x[(t > 0.1) & (t < 0.9)]))) < 0.05  # still: ~0 once gravity is off
    assert dash.stats.samples_out * 7 < dash.stats.samples_in


def test_trial_events_phase_and_document(saved: Saved) -> None:
    _, _, rrd = saved
    t, texts = rrd.column("/events", "TextLog:text")
    kinds = ["prompt", "settle", "hold_start", "hold_end", "trial_end", "rest"]  # no exposure
    # each line starts with its session time: the log's own time column is cut short
    assert [s.split()[1] for s in texts] == [*kinds * 2, "note", "session_end"]
    assert texts[0] == "00:00 prompt a0 2 Hz #1"
    assert texts[4] == "00:09 trial_end a0 2 Hz #1 completed"
    assert t[2] == pytest.approx(3.0)
    assert t[-1] == pytest.approx(19.5)
    _, states = rrd.column("/trial/phase", "StateChange:state")
    assert states[:3] == ["a0 2 Hz #1 announced", "a0 2 Hz #1 settling", "a0 2 Hz #1 hold (steady)"]
    assert states[5] == "rest"
    td, docs = rrd.column("/trial/current", "TextDocument:text")
    during_hold = [d for tt, d in zip(td, docs, strict=True) if 5.0 < tt < 8.5]
    assert during_hold
    assert "a1" not in during_hold[0]
    assert "# Trial 1 of 2 · a0 · 2 Hz" in during_hold[0]
    assert "## HOLD · 3 s left" in during_hold[1]
    _, vdv = rrd.column("/exposure/vdv", "Scalars:scalars")
    assert vdv == [1.0, 2.0]
    assert not any(name.startswith("/exposure/attempt") for name in rrd.timed.column_names)


def test_stht_live_trial_and_curves(saved: Saved) -> None:
    _, _, rrd = saved
    for head, attr in (("forehead", "gain_forehead"), ("backhead", "gain_backhead")):
        t, vals = rrd.column(f"/stht/trial/{head}", "Scalars:scalars")
        assert t.tolist() == pytest.approx([9.0, 18.5])  # hold_end of each trial
        assert vals == pytest.approx([getattr(tr, attr) for tr in TRIALS], rel=0.01)
        tl, live = rrd.column(f"/stht/live/{head}", "Scalars:scalars")
        values = [v for v in live if v != []]  # [] marks the Clear that starts each hold's line
        # about once a second during each 6 s hold
        assert 8 <= len(values) <= 14
        assert len(live) - len(values) == len(TRIALS)
        assert np.all(np.diff(tl)[np.diff(tl) < 3] > 0.9)
    # the study's head: the mean of the two sensors' STHT, live and per hold
    _, head = rrd.column("/stht/trial/head", "Scalars:scalars")
    assert head == pytest.approx([(tr.gain_forehead + tr.gain_backhead) / 2 for tr in TRIALS],
                                 rel=0.01)
    # the model's value at the hold's frequency beside the live estimate (a0 at 2 Hz: 1.5)
    tm, model = rrd.column("/stht/live/model", "Scalars:scalars")
    at_a0 = [v for tt, v in zip(tm, model, strict=True) if v != [] and tt < 9.5]
    assert 4 <= len(at_a0) <= 7
    assert at_a0 == pytest.approx([1.5] * len(at_a0))
    assert all(v == [] for tt, v in zip(tm, model, strict=True) if tt > 9.5)  # no model for a1


def test_health_logged(saved: Saved) -> None:
    _, _, rrd = saved
    _, rate = rrd.column("/health/backhead/delivered_hz", "Scalars:scalars")
    assert set(rate) == {1599.0}
    _, drops = rrd.column("/health/plate/drops", "Scalars:scalars")
    assert set(drops) == {3.0}
    _, batt = rrd.column("/health/seat/battery_v", "Scalars:scalars")
    assert set(batt) == {3.9}
    _, summary = rrd.column("/health/summary", "TextDocument:text")
    assert "| seat | 1598 | 2 | 0 | 3.90 |" in summary[-1]
    assert "expected 1600 Hz" in summary[-1]


def test_blueprint_sent_with_the_recording(saved: Saved) -> None:
    path, _, _ = saved
    origins = blueprint_origins(path)
    assert "/accel" in origins  # two plots: head sensors, seat and plate
    # the curve view's origin is the parent of the running posture's plot
    assert {"/trial/current", "/stht/live", "/stht/curve", "/events", "/exposure",
            "/health/summary"} <= origins


def accel_chunk_spans(path: Path) -> dict[str, list[float]]:
    """placement -> the time span (s) of each /accel chunk in ``path``, in file order."""
    spans: dict[str, list[float]] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        if chunk.entity_path.startswith("/accel/") and not chunk.is_static:
            t = chunk.to_record_batch().column("time").cast(pa.int64()).to_numpy()
            spans.setdefault(chunk.entity_path.split("/")[-1], []).append((t[-1] - t[0]) * 1e-9)
    return spans


def _save(path: Path, n_trials: int) -> tuple[int, float]:
    """Bytes of the .rrd that ``--live-save`` writes for ``n_trials`` 13.5 s trials, data span s."""
    items = list(synth_stream([SynthTrial("a0", 1.0 + 0.5 * i, 1, 1.2, 0.9)
                               for i in range(n_trials)], hold_s=10.0))
    dash = open_dashboard(LiveOptions(save=path), postures=["a0"], echo=lambda s: None)
    assert dash is not None
    for item in items:
        dash(item)
    dash.close()
    assert dash.warnings == []
    span_s = max(int(i.t_ns[-1]) for i in items if isinstance(i, SampleBatch)) * 1e-9
    return path.stat().st_size, span_s


def test_saved_rrd_grows_several_times_slower_than_at_the_viewers_pace(tmp_path: Path) -> None:
    # Before the archive stream, this simulated minute wrote 51 kB/s (2.8 MB: one ~1.9 kB chunk
    # per ~0.15 s batch and sensor, 60 % of it schema and metadata), 82 kB/s in real time.
    size1, span1 = _save(tmp_path / "one.rrd", 1)
    size4, span4 = _save(tmp_path / "four.rrd", 4)
    assert span4 > 50
    growth = (size4 - size1) / (span4 - span1)  # without the one-off blueprint and properties
    assert growth < 24_000
    assert size4 / span4 < 26_000
    # ... and it still holds every decimated sample, not a thinner stream.
    rrd = read_rrd(tmp_path / "four.rrd", "/accel/**")
    for p in PLACEMENTS:
        t, v = rrd.column(f"/accel/{p}", "Scalars:scalars")
        assert len(t) > 0.95 * 200 * span4
        assert np.all(np.diff(t) > 0)
        assert np.isfinite(np.asarray(v, dtype=np.float64)).all()
        spans = accel_chunk_spans(tmp_path / "four.rrd")[p]
        assert len(spans) <= math.ceil(span4 / ARCHIVE_BATCH_S) + 1


def test_viewer_gets_fewer_larger_messages_and_the_archive_the_same_panels(
        tmp_path: Path) -> None:
    view = rr.RecordingStream("wbv-test")
    view.set_sinks(rr.FileSink(str(tmp_path / "v.rrd")))  # stands in for a viewer
    arc = archive_recording("wbv-test", view.get_recording_id())
    arc.set_sinks(rr.FileSink(str(tmp_path / "a.rrd")))
    dash = Dashboard(view, archive=arc, estimate=lockin_estimator(), postures=["a0", "a1"])
    for item in synth_stream(TRIALS):
        dash(item)
    dash.close()
    assert dash.warnings == []
    v_spans, a_spans = accel_chunk_spans(tmp_path / "v.rrd"), accel_chunk_spans(tmp_path / "a.rrd")
    for p in PLACEMENTS:
        assert max(v_spans[p]) < 0.4  # the scrolling plot moves in steps of ~0.3 s
        assert len(v_spans[p]) > 50
        assert max(a_spans[p]) > ARCHIVE_BATCH_S - 0.5  # the file: few, large chunks
        assert len(a_spans[p]) <= 3
    v, a = read_rrd(tmp_path / "v.rrd"), read_rrd(tmp_path / "a.rrd")
    for p in PLACEMENTS:  # the viewers get every other sample (100 Hz), the file all (200 Hz)
        tv, xv = v.column(f"/accel/{p}", "Scalars:scalars")
        ta, xa = a.column(f"/accel/{p}", "Scalars:scalars")
        assert tv.tolist() == ta[::2].tolist()
        assert xv == xa[::2]
    for entity, component in [("/events", "TextLog:text"), ("/trial/current", "TextDocument:text"),
                              ("/stht/trial/forehead", "Scalars:scalars"),
                              ("/stht/curve/running/head", "Points2D:positions"),
                              ("/health/summary", "TextDocument:text")]:
        tv, xv = v.column(entity, component)
        ta, xa = a.column(entity, component)
        assert tv.tolist() == ta.tolist()
        assert xv == xa
    # health scalars, which no panel plots, go to the file only
    assert not [c for c in v.timed.column_names if c.startswith("/health/seat/")]
    assert a.column("/health/seat/delivered_hz", "Scalars:scalars")[1]
    ids = {e.recording_id for path in ("v.rrd", "a.rrd")
           for e in rr.chunk.RrdReader(tmp_path / path).recordings()}
    assert ids == {view.get_recording_id()}  # one recording: a viewer merges the two
    assert blueprint_origins(tmp_path / "a.rrd") == blueprint_origins(tmp_path / "v.rrd")


def test_unchanged_text_is_not_logged_again_every_second(tmp_path: Path) -> None:
    rec = rr.RecordingStream("wbv-test")
    rec.set_sinks(rr.FileSink(str(tmp_path / "h.rrd")))
    dash = Dashboard(archive=rec)
    for s in range(120):  # two minutes of health, all sensors steady
        for p in PLACEMENTS:
            dash(Health(p, s * 1_000_000_000, 1600.0, 1600.0, 1600 * s, 0, 0, 0, True))
    dash.close()
    t, summary = read_rrd(tmp_path / "h.rrd").column("/health/summary", "TextDocument:text")
    # the table as each sensor first reports, then again every 30 s (so that a viewer at its
    # memory limit, dropping its oldest data, still has a recent row to show)
    assert 4 <= len(summary) <= 10
    assert np.max(np.diff(t)) <= TEXT_REFRESH_S + 1.0  # + one health period
    assert t[-1] >= 90.0
    assert all(f"| {NAMES[p]} | 1600 | 0 | 0 | — |" in summary[-1] for p in PLACEMENTS)
    _, rate = read_rrd(tmp_path / "h.rrd").column("/health/seat/delivered_hz", "Scalars:scalars")
    assert len(rate) == 120  # the scalars are still logged each second


def closed_port() -> int:
    """A 127.0.0.1 port nobody listens on (bound then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_unreachable_viewer_lets_the_stream_complete(tmp_path: Path) -> None:
    url = f"rerun+http://127.0.0.1:{closed_port()}/proxy"
    said: list[str] = []
    started = time.monotonic()
    dash = open_dashboard(LiveOptions(connect=url, save=tmp_path / "s.rrd"), echo=said.append)
    assert dash is not None  # the file sink still works
    assert len(said) == 1
    assert "cannot be reached" in said[0]
    assert url in said[0]
    bus = Bus()
    seen: list[StreamItem] = []
    bus.subscribe(seen.append, critical=True, name="recorder")
    bus.subscribe(dash, name="dashboard")
    items = list(synth_stream(TRIALS[:1]))
    for item in items:
        bus.publish(item)
    dash.close()
    assert seen == items
    assert bus.warnings == []
    assert time.monotonic() - started < 4.0  # no 5 s gRPC connect stall
    _, vals = read_rrd(tmp_path / "s.rrd").column("/stht/trial/forehead", "Scalars:scalars")
    assert vals == pytest.approx([TRIALS[0].gain_forehead], rel=0.01)


def test_unreachable_viewer_alone_gives_no_dashboard() -> None:
    said: list[str] = []
    url = f"rerun+http://127.0.0.1:{closed_port()}/proxy"
    assert open_dashboard(LiveOptions(connect=url), echo=said.append) is None
    assert said
    assert "session goes on" in said[0]
    assert open_dashboard(LiveOptions(), echo=said.append) is None


def test_a_failing_estimator_is_warned_once_and_never_raises(tmp_path: Path) -> None:
    calls: list[float] = []

    def broken(seat: np.ndarray, head: np.ndarray, t_s: np.ndarray, f_hz: float) -> complex:
        calls.append(f_hz)
        raise ZeroDivisionError("boom")

    rec = rr.RecordingStream("wbv-test")
    rec.set_sinks(rr.FileSink(str(tmp_path / "b.rrd")))
    dash = Dashboard(rec, estimate=broken)
    bus = Bus()
    bus.subscribe(dash, name="dashboard")
    for item in synth_stream(TRIALS):
        bus.publish(item)
    dash.close()
    assert len(calls) > 5  # still subscribed, still estimating
    assert bus.warnings == []
    assert len(dash.warnings) == 1
    assert "boom" in dash.warnings[0]
    _, texts = read_rrd(tmp_path / "b.rrd").column("/events", "TextLog:text")
    assert texts[-1] == "00:19 note — all done"


def test_lockin_estimator_is_head_over_seat() -> None:
    t = np.arange(0, 4, 1 / 200)
    seat = 2.0 * np.sin(2 * np.pi * 3 * t)
    head = 3.0 * np.sin(2 * np.pi * 3 * t - 0.5)
    h = lockin_estimator()(seat, head, t, 3.0)
    assert abs(h) == pytest.approx(1.5, rel=1e-6)
    assert np.angle(h) == pytest.approx(-0.5, abs=1e-6)


@pytest.mark.parametrize(("opts", "hint"), [
    (LiveOptions(connect="localhost:9876"), "--live-connect"),
    (LiveOptions(connect="rerun+http://127.0.0.1:notaport/proxy"), "--live-connect"),
    (LiveOptions(save=Path("out/live.mcap")), "--live-save"),
    (LiveOptions(live=True, memory_limit="lots"), "--live-memory-limit"),
])
def test_bad_live_options_are_rejected(opts: LiveOptions, hint: str) -> None:
    with pytest.raises(typer.BadParameter) as err:
        opts.check()
    assert err.value.param_hint == hint


def test_good_live_options_pass() -> None:
    LiveOptions(live=True, connect="rerun+http://127.0.0.1:9876/proxy", web=True,
                save=Path("out/x.rrd"), memory_limit="25%").check()


def test_web_viewer_served_on_localhost_only(tmp_path: Path) -> None:
    from daq.live.sinks import SinkSpec, open_sinks, port_open

    grpc_port, web_port = closed_port(), closed_port()
    opened = open_sinks(SinkSpec(web=True, grpc_port=grpc_port, web_port=web_port,
                                 memory_limit="64MiB"))
    try:
        assert opened.warnings == []
        assert opened.web_url is not None
        assert opened.web_url.startswith(f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp")
        assert port_open("127.0.0.1", web_port)
        assert port_open("127.0.0.1", grpc_port)
        listening = Path("/proc/net/tcp").read_text().split("\n")[1:]
        # local_address column: hex IP:port; 0100007F is 127.0.0.1
        ours = [ln.split()[1] for ln in listening if ln.strip()
                and int(ln.split()[1].split(":")[1], 16) in (grpc_port, web_port)
                and ln.split()[3] == "0A"]
        assert ours
        assert all(a.startswith("0100007F:") for a in ours)
        rec = rr.RecordingStream("wbv-test")
        rec.set_sinks(*opened.sinks)
        dash = Dashboard(rec, on_close=opened.close)
        for item in synth_stream(TRIALS[:1], hold_s=2.0):
            dash(item)
        dash.close()
        assert dash.warnings == []
        assert all(p.poll() is not None for p in opened.owned)  # the web server is stopped
    finally:
        opened.close()


def test_live_save_with_a_viewer_writes_the_file_on_its_own_stream(tmp_path: Path) -> None:
    from daq.live.sinks import SinkSpec, grpc_url, open_sinks

    grpc_port = closed_port()
    server = open_sinks(SinkSpec(web=True, grpc_port=grpc_port, web_port=closed_port(),
                                 memory_limit="64MiB"))
    try:
        assert server.warnings == []
        said: list[str] = []
        dash = open_dashboard(LiveOptions(connect=grpc_url("127.0.0.1", grpc_port),
                                          save=tmp_path / "w.rrd"), echo=said.append)
        assert dash is not None
        assert said == []
        for item in synth_stream(TRIALS[:1]):
            dash(item)
        dash.close()
        assert dash.warnings == []
    finally:
        server.close()
    spans = accel_chunk_spans(tmp_path / "w.rrd")
    assert all(len(spans[p]) <= 3 for p in PLACEMENTS)  # archive batching, not the viewer's
    _, vals = read_rrd(tmp_path / "w.rrd").column("/stht/trial/forehead", "Scalars:scalars")
    assert vals == pytest.approx([TRIALS[0].gain_forehead], rel=0.01)


def test_viewer_that_dies_mid_session_is_warned_once(tmp_path: Path) -> None:
    from daq.live.sinks import SinkSpec, open_sinks

    opened = open_sinks(SinkSpec(web=True, grpc_port=closed_port(), web_port=closed_port(),
                                 save_path=tmp_path / "d.rrd", memory_limit="64MiB"))
    try:
        assert opened.warnings == []
        rec = rr.RecordingStream("wbv-test")
        rec.set_sinks(*opened.sinks)
        dash = Dashboard(rec, on_close=opened.close, viewer_lost=lambda: opened.lost,
                         stop_when_lost=opened.viewers_only)
        opened.watch(period_s=0.05)
        items = list(synth_stream(TRIALS))
        half = len(items) // 2
        for item in items[:half]:
            dash(item)
        opened.owned[0].terminate()  # the web server this test started
        deadline = time.monotonic() + 10.0
        while opened.lost is None and time.monotonic() < deadline:
            time.sleep(0.01)  # polling the watch thread, not waiting out a duration
        assert opened.lost is not None
        for item in items[half:]:
            dash(item)
        dash.close()
        assert len(dash.warnings) == 1
        assert "exited" in dash.warnings[0]
        assert "live recording go on" in dash.warnings[0]
    finally:
        opened.close()
    _, texts = read_rrd(tmp_path / "d.rrd", "/events").column("/events", "TextLog:text")
    assert texts[-1] == "00:19 note — all done"  # the file sink kept everything


def test_viewer_that_dies_beside_an_archive_is_dropped_and_the_file_keeps_all(
        tmp_path: Path) -> None:
    from daq.live.sinks import SinkSpec, archive_recording, open_sinks

    opened = open_sinks(SinkSpec(web=True, grpc_port=closed_port(), web_port=closed_port(),
                                 save_path=tmp_path / "a.rrd", memory_limit="64MiB"))
    try:
        rec = rr.RecordingStream("wbv-test")
        rec.set_sinks(*[s for s in opened.sinks if s is not opened.file_sink])
        arc = archive_recording("wbv-test", rec.get_recording_id())
        assert opened.file_sink is not None
        arc.set_sinks(opened.file_sink)
        dash = Dashboard(rec, archive=arc, on_close=opened.close,
                         viewer_lost=lambda: opened.lost, stop_when_lost=opened.viewers_only)
        opened.watch(period_s=0.05)
        items = list(synth_stream(TRIALS))
        half = len(items) // 2
        for item in items[:half]:
            dash(item)
        assert dash.viewing
        opened.owned[0].terminate()
        deadline = time.monotonic() + 10.0
        while opened.lost is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert opened.lost is not None
        for item in items[half:]:
            dash(item)
        assert not dash.viewing  # no more sends to a viewer that is gone
        dash.close()
        assert len(dash.warnings) == 1
        assert "live view stopped, the session and its .rrd file go on" in dash.warnings[0]
    finally:
        opened.close()
    _, texts = read_rrd(tmp_path / "a.rrd", "/events").column("/events", "TextLog:text")
    assert texts[-1] == "00:19 note — all done"  # the archive kept everything


def test_lost_viewer_with_nothing_else_to_write_stops_the_dashboard() -> None:
    from daq.live.sinks import SinkSpec, open_sinks

    opened = open_sinks(SinkSpec(web=True, grpc_port=closed_port(), web_port=closed_port(),
                                 memory_limit="64MiB"))
    try:
        assert opened.viewers_only
        rec = rr.RecordingStream("wbv-test")
        rec.set_sinks(*opened.sinks)
        dash = Dashboard(rec, on_close=opened.close, viewer_lost=lambda: opened.lost,
                         stop_when_lost=opened.viewers_only)
        opened.watch(period_s=0.05)
        items = list(synth_stream(TRIALS[:1]))
        for item in items[:100]:
            dash(item)
        opened.owned[0].terminate()
        deadline = time.monotonic() + 10.0
        while opened.lost is None and time.monotonic() < deadline:
            time.sleep(0.01)
        bus = Bus()
        seen: list[StreamItem] = []
        bus.subscribe(seen.append, critical=True)
        bus.subscribe(dash)
        for item in items[100:]:
            bus.publish(item)
        before = dash.stats.items
        dash.close()
        assert seen == items[100:]
        assert bus.warnings == []
        assert len(dash.warnings) == 1
        assert "dashboard stopped" in dash.warnings[0]
        assert before < len(items)  # it stopped taking items once the viewer was gone
    finally:
        opened.close()


def test_timeline_starts_at_the_session_start_on_a_real_clock(saved: Saved,
                                                             tmp_path: Path) -> None:
    """A real run's clock reads hours since boot: the dashboard shows session time."""
    import dataclasses

    offset = 12_345 * 1_000_000_000  # a monotonic clock three hours after boot
    path = tmp_path / "shifted.rrd"
    dash = open_dashboard(LiveOptions(save=path), postures=["a0", "a1"], echo=lambda s: None,
                          curves={"a0": (np.array([1.0, 2.0, 3.0]), np.array([1.1, 1.5, 1.2]))},
                          t0_ns=offset)
    assert dash is not None
    for item in synth_stream(TRIALS, session_end=True):
        dash(dataclasses.replace(item, t_ns=item.t_ns + offset))
    dash.close()
    shifted, plain = read_rrd(path), saved[2]
    for entity, component in (("/events", "TextLog:text"), ("/stht/trial/forehead",
                                                            "Scalars:scalars")):
        t_shift, v_shift = shifted.column(entity, component)
        t_plain, v_plain = plain.column(entity, component)
        assert v_shift == v_plain
        assert t_shift == pytest.approx(t_plain, abs=1e-6)
    t_acc, _ = shifted.column("/accel/seat", "Scalars:scalars")
    assert 0 <= t_acc[0] < 1.0
