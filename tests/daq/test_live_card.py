"""What the operator reads on the live dashboard, checked on the saved stream read back with
rerun's own reader: the trial card at each phase, the session's progress, one colour per
placement, the head curve by the study's definition, the axes fitted to each trial, and how
the dashboard and the terminal panel say that what they show is old."""

from __future__ import annotations

import io
import itertools
import os
import re
import signal
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rerun as rr

from daq.cli.live import LiveOptions, open_dashboard
from daq.live import Dashboard
from daq.live.blueprint import COLORS, HEAD_PLACEMENTS, accel_range
from daq.live.card import CardState, PlannedTrial, Progress, duration_text, trial_card
from daq.live.sinks import LinkProbe, archive_recording
from daq.stream import PLACEMENTS, Event, Health
from tests.daq.test_live import MODEL, PLAN, TRIALS, Rrd, read_rrd, synth_stream

#: the wall clock the dashboard prints on its card (a fixed instant: cards are compared)
CLOCK_S = 1_700_000_000.0
#: trial i of ``synth_stream(TRIALS)``: (prompt, hold start, hold end) in session s
TIMES = [(0.5, 3.0, 9.0), (10.0, 12.5, 18.5)]


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> Rrd:
    path = tmp_path_factory.mktemp("card") / "card.rrd"
    rec = archive_recording("wbv-test")
    rec.set_sinks(rr.FileSink(str(path)))
    from daq.cli.live import lockin_estimator

    dash = Dashboard(archive=rec, estimate=lockin_estimator(), model_curves=MODEL,
                     progress=Progress(PLAN), wall_clock=lambda: CLOCK_S)
    for item in synth_stream(TRIALS, session_end=True):
        dash(item)
    dash.close()
    assert dash.warnings == []
    return read_rrd(path)


def cards(rrd: Rrd) -> list[tuple[float, str]]:
    t, docs = rrd.column("/trial/current", "TextDocument:text")
    return list(zip(t.tolist(), docs, strict=True))


def running_trial(t_s: float) -> int | None:
    """Index of the trial whose prompt..hold end holds ``t_s``, None between trials."""
    return next((i for i, (p, _, e) in enumerate(TIMES) if p <= t_s <= e + 0.01), None)


def test_every_card_says_which_trial_of_how_many_and_the_session_time_left(saved: Rrd) -> None:
    shown = cards(saved)
    assert shown[0][1].startswith("# Waiting for the first trial\n## Next: Trial 1 of 2 · a0")
    assert shown[-1][1].startswith("# Session completed")
    left = []
    for t, text in shown[:-1]:
        i = running_trial(t)
        if i is not None:
            assert f"# Trial {i + 1} of 2 · {TRIALS[i].posture} · " in text, (t, text)
        else:  # before the first trial or resting: the next one, by number
            nxt = next((k for k, (p, _, _) in enumerate(TIMES) if p > t), None)
            if nxt is None:
                assert "Next" not in text  # the rest after the last trial
            else:
                assert f"## Next: Trial {nxt + 1} of 2 · {TRIALS[nxt].posture}" in text, text
        m = re.search(r"session about \*\*(\d+) s\*\* left · (\d) of 2 done", text)
        assert m, text
        left.append(float(m.group(1)))
        assert int(m.group(2)) == sum(e < t for _, _, e in TIMES)
    # counts down with the session (never up by more than a rounding), to nothing at the end
    assert all(b <= a + 1.0 for a, b in itertools.pairwise(left))
    assert left[-1] <= 1.0
    assert left[0] == pytest.approx(sum(p.hold_s + p.rest_s for p in PLAN) - PLAN[-1].rest_s,
                                     abs=1.0)


def test_each_phase_reads_its_name_and_time_left(saved: Rrd) -> None:
    phase_at = {t: text.split("\n")[1] for t, text in cards(saved)}
    assert phase_at[0.5] == "## ANNOUNCED · for 0 s"
    assert phase_at[1.0] == "## SETTLING · 2 s left"
    assert phase_at[3.0] == "## HOLD · 6 s left"
    assert phase_at[9.0] == "## HOLD OVER · for 0 s"
    assert [text for t, text in cards(saved) if t == 9.0][-1].split("\n")[1] in (
        "## HOLD OVER · for 0 s", "## DONE · completed")
    rest = [text for t, text in cards(saved) if 9.0 < t < 10.0]
    assert rest
    assert rest[0].startswith("# Rest · 1 s left\n## Next: Trial 2 of 2 · a1 · 3 Hz")
    prompt = next(text for t, text in cards(saved) if t == 10.0)
    assert "Tell the subject: *Posture a1.*" in prompt


def test_no_card_shows_the_stht_of_another_trial(saved: Rrd) -> None:
    with_stht = 0
    for t, text in cards(saved):
        i = running_trial(t)
        m = re.search(r"head \(mean\) ([\d.]+)\*\*.*forehead ([\d.]+) · back of head ([\d.]+)",
                      text)
        if i is None or t < TIMES[i][1]:  # rest, prompt, settle: nothing measured yet
            assert "STHT" not in text, (t, text)
            continue
        if m is None:
            continue  # the hold's first second
        with_stht += 1
        tr = TRIALS[i]
        assert float(m.group(2)) == pytest.approx(tr.gain_forehead, abs=0.02), (t, text)
        assert float(m.group(3)) == pytest.approx(tr.gain_backhead, abs=0.02), (t, text)
        assert float(m.group(1)) == pytest.approx((tr.gain_forehead + tr.gain_backhead) / 2,
                                                  abs=0.02)
    assert with_stht >= 8
    # the model's head value at the hold's frequency beside the live one (a0 at 2 Hz: 1.5)
    assert "(model 1.50)" in next(text for t, text in cards(saved) if 4 < t < 9)


def test_the_card_carries_the_clock_time_of_its_data(saved: Rrd) -> None:
    stamp = time.strftime("%H:%M:%S", time.localtime(CLOCK_S))
    assert all(f"data of `{stamp}`" in text for _, text in cards(saved))


def packed(rgb: tuple[int, int, int]) -> int:
    """An RGB colour as rerun stores it: 0xRRGGBBAA."""
    r, g, b = rgb
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


def test_one_colour_per_placement_in_every_panel(saved: Rrd) -> None:
    used: dict[str, set[int]] = {}
    for p in PLACEMENTS:
        used.setdefault(p, set()).add(saved.static_value(f"/accel/{p}", "SeriesLines:colors"))
    for loc in ("head", *HEAD_PLACEMENTS):
        used.setdefault(loc, set()).add(
            saved.static_value(f"/stht/live/{loc}", "SeriesLines:colors"))
        for entity in (f"/stht/curve/running/{loc}", f"/stht/curve/a0/{loc}"):
            _, colors = saved.rows(entity, "Points2D:colors")
            used[loc].update(c for row in colors for c in row)
    used.setdefault("model", set()).add(
        saved.static_value("/stht/live/model", "SeriesPoints:colors"))
    _, strips = saved.rows("/stht/curve/running/model", "LineStrips2D:colors")
    used["model"].update(c for row in strips for c in row)
    _, labels = saved.rows("/stht/curve/running/legend", "Points2D:labels")
    _, colors = saved.rows("/stht/curve/running/legend", "Points2D:colors")
    names = {"head (mean)": "head", "forehead": "forehead", "back of head": "backhead",
             "model": "model"}
    for row_labels, row_colors in zip(labels, colors, strict=True):
        for label, color in zip(row_labels, row_colors, strict=True):
            if label in names:
                used[names[label]].add(color)
    assert {k: v for k, v in used.items()} == {k: {packed(COLORS[k])} for k in used}
    assert len({COLORS[k] for k in used}) == len(used)  # and no two share one


def test_head_curve_by_the_study_definition(saved: Rrd) -> None:
    for posture, tr in zip(("a0", "a1"), TRIALS, strict=True):
        _, head = saved.rows(f"/stht/curve/{posture}/head", "Points2D:positions")
        f, value = head[-1][0]
        assert f == tr.frequency_hz
        assert value == pytest.approx((tr.gain_forehead + tr.gain_backhead) / 2, rel=0.01)
    # the running plot switches to the posture announced, empty until its hold is done
    t, running = saved.rows("/stht/curve/running/head", "Points2D:positions")
    rows = list(zip(t.tolist(), running, strict=True))
    assert [len(p) for tt, p in rows if TIMES[0][2] < tt < TIMES[1][0]][-1] == 1  # a0's done
    assert next(len(p) for tt, p in rows if tt >= TIMES[1][0]) == 0  # a1 announced
    assert len(running[-1]) == 1
    _, legend = saved.rows("/stht/curve/running/legend", "Points2D:labels")
    assert [row[-1] for row in legend][-1] == "posture a1"
    # the model as a line through the injected curve (a0: 1.5 at 2 Hz)
    _, strips = saved.rows("/stht/curve/running/model", "LineStrips2D:strips")
    line = np.array(strips[0][0])
    assert np.interp(2.0, line[:, 0], line[:, 1]) == pytest.approx(1.5)


def test_live_point_of_the_hold_beside_the_model(saved: Rrd) -> None:
    t, labels = saved.rows("/stht/curve/running/live", "Points2D:labels")
    during = [row[1] for tt, row in zip(t.tolist(), labels, strict=True)
              if TIMES[0][1] < tt < TIMES[0][2] and row]
    assert during
    assert re.fullmatch(r"this hold 1\.(09|10|11) · model 1\.50", during[-1])
    # gone at the next prompt
    t_live, pos = saved.rows("/stht/curve/running/live", "Points2D:positions")
    assert [p for tt, p in zip(t_live.tolist(), pos, strict=True) if tt == TIMES[1][0]] == [[]]


def blueprint_ranges(path: Path) -> list[set[tuple[float, float]]]:
    """The acceleration axes' ranges of each blueprint stored in ``path``."""
    reader = rr.chunk.RrdReader(path)
    out = []
    for entry in reader.blueprints():
        table = reader.stream(store=entry).collect().reader(index="blueprint").to_arrow_table()
        out.append({tuple(v[0]) for c in table.column_names
                    if c.endswith("ScalarAxis:range") for v in table.column(c).to_pylist() if v})
    return out


def test_viewers_get_acceleration_axes_fitted_to_each_trial(tmp_path: Path) -> None:
    view = rr.RecordingStream("wbv-test")
    view.set_sinks(rr.FileSink(str(tmp_path / "v.rrd")))
    arc = archive_recording("wbv-test", view.get_recording_id())
    arc.set_sinks(rr.FileSink(str(tmp_path / "a.rrd")))
    dash = Dashboard(view, archive=arc, model_curves=MODEL, progress=Progress(PLAN))
    for item in synth_stream(TRIALS):
        dash(item)
    dash.close()
    # 3 mm at 2 Hz: the plate's peak (4 pi)^2 0.003 = 0.47 m/s^2, the head's 1.5 times that
    want = [{(-accel_range(0.474), accel_range(0.474)),
             (-accel_range(0.474 * 1.5), accel_range(0.474 * 1.5))},
            {(-accel_range(1.066), accel_range(1.066))}]
    got = blueprint_ranges(tmp_path / "v.rrd")
    assert set() in got  # the first layout, before any trial: fitted by the viewer
    assert all(w in got for w in want)
    # the saved file keeps one layout, whose axes fit the data at whatever time is browsed
    assert blueprint_ranges(tmp_path / "a.rrd") == [set()]


def test_acceleration_ranges_hold_the_peak_and_number_their_ticks() -> None:
    for peak in np.geomspace(0.01, 30.0, 200):
        r = accel_range(peak)
        assert r >= 1.3 * peak - 1e-12
        assert not 0.5 <= r < 1.0  # a plot of ±0.5..±0.9 numbers only its zero
    assert accel_range(0.474) == 1.2


def test_card_text_for_a_pause_and_the_end() -> None:
    paused = trial_card(CardState(trial_id="a0-2.00hz-r1", posture="a0", frequency_hz=2.0,
                                  phase="hold_start", phase_left_s=12.0, number=3, total=36,
                                  paused="sensor fault: seat silent", done=2,
                                  session_left_s=4000.0))
    assert paused.split("\n")[:3] == ["# Trial 3 of 36 · a0 · 2 Hz", "## HOLD · 12 s left",
                                      "## PAUSED — sensor fault: seat silent"]
    assert "session about **1 h 07 min** left · 2 of 36 done" in paused
    end = trial_card(CardState(phase="rest", ended="aborted", total=36, done=20))
    assert end.startswith("# Session aborted\n20 of 36 done")
    assert [duration_text(s) for s in (5.2, 59.4, 61.0, 3600.0, 3601.0)] == \
        ["5 s", "59 s", "2 min", "1 h 00 min", "1 h 01 min"]


def test_progress_of_a_resumed_session_counts_the_kept_trials() -> None:
    plan = [PlannedTrial(f"t{i}", "a0", 1.0 + i, 10.0, 5.0) for i in range(4)]
    plan.append(PlannedTrial("t4", "a3", 5.0, 10.0, 5.0, planned=False))  # skipped by the plan
    p = Progress(plan, done={"t0", "t1"})
    assert (p.total, p.done, p.number("t2")) == (5, 2, 3)
    # announcing t2: its hold and rest, then t3 without a rest after it
    assert p.left_s("t2", "prompt", 2.0) == pytest.approx(2.0 + 15.0 + 10.0)
    assert p.left_s("t2", "settle", 1.0, 3.0) == pytest.approx(1.0 + 7.0 + 5.0 + 10.0)
    p.finish("t2")
    assert p.left_s("t2", "rest", 4.0) == pytest.approx(4.0 + 10.0)
    assert [t.trial_id for t in p.upcoming("t2")] == ["t3"]


class FakeStream:
    """A recording stream's flush, timed against a fake clock (for ``LinkProbe``)."""

    def __init__(self, clock: list[float], takes_s: list[float | None]) -> None:
        self.clock, self.takes_s = clock, takes_s

    def flush(self, timeout_sec: float) -> None:
        took = self.takes_s.pop(0)
        self.clock[0] += timeout_sec if took is None else took
        if took is None:
            raise RuntimeError("Flush timed out - not all log messages were sent")


def test_link_probe_reports_the_flush_time_and_a_flush_that_does_not_end() -> None:
    clock = [100.0]
    rec: Any = FakeStream(clock, [0.2, None, None, 0.1])
    probe = LinkProbe(rec, timeout_s=5.0, now=lambda: clock[0])
    assert probe.probe()
    assert probe.lag_s == pytest.approx(0.2)
    assert not probe.probe()
    clock[0] += 2.0  # the period between probes
    assert not probe.probe()
    assert probe.lag_s == pytest.approx(12.0)  # since the unfinished flush began
    assert probe.probe()
    assert probe.lag_s == pytest.approx(0.1)


def test_freshness_line_and_card_when_the_link_falls_behind(tmp_path: Path) -> None:
    lag = [0.4]
    view = rr.RecordingStream("wbv-test")
    view.set_sinks(rr.FileSink(str(tmp_path / "v.rrd")))  # stands in for a viewer
    dash = Dashboard(view, progress=Progress(PLAN), wall_clock=lambda: CLOCK_S,
                     link_lag=lambda: lag[0])
    now = time.strftime("%H:%M:%S", time.localtime(CLOCK_S))
    line = dash.freshness()
    assert line is not None
    assert line == (f"live view: link 0.4 s · card should read {now} (older: view behind)",
                    False)
    assert len(line[0]) <= 76  # inside the panel's border in 80 columns
    lag[0] = 12.0
    line = dash.freshness()
    assert line is not None
    assert line[1]
    assert line[0] == "LIVE VIEW 12 s BEHIND: viewer takes no data (dropped at 30 s)"
    dash(Health("seat", 1_000_000_000, 1600.0, 1600.0, 1600, 0, 0, 0, True))
    dash.close()
    _, texts = read_rrd(tmp_path / "v.rrd").column("/trial/current", "TextDocument:text")
    assert "**viewer link 12 s behind**" in texts[-1]
    assert "viewer link" not in texts[0]  # 0.4 s: not worth a word


def test_terminal_panel_says_when_its_status_is_old() -> None:
    from rich.console import Console

    from protocols.interfaces import RunStatus
    from protocols.operator import STALE_S, TerminalOperator, render
    from protocols.states import State

    def text(panel: Any) -> str:
        out = Console(file=io.StringIO(), width=120)
        out.print(panel)
        return str(out.file.getvalue())  # type: ignore[attr-defined]

    st = RunStatus(state=State.HOLDING, total=4, countdown_s=12.0)
    assert "NO UPDATE" not in text(render(st, age_s=0.5))
    assert f"NO UPDATE FROM THE RUN FOR {STALE_S + 2:.0f} s" in text(render(st, age_s=STALE_S + 2))
    assert "live view 12 s behind" in text(render(st, live=("live view 12 s behind", True)))
    # the panel's own refresh notices a run that stopped updating it (a fake clock)
    clock = [0.0]
    console = Console(file=io.StringIO(), width=120, force_terminal=True)
    op = TerminalOperator(console, io.StringIO(""), live=lambda: ("live view ok", False),
                          now=lambda: clock[0])
    op.update(st)
    clock[0] = STALE_S + 5.0
    deadline = time.monotonic() + 5.0
    out = ""
    while "NO UPDATE" not in out and time.monotonic() < deadline:
        out = console.file.getvalue()  # type: ignore[attr-defined]
        time.sleep(0.02)  # polling the refresh thread's output, not waiting out a duration
    op.close()
    assert f"NO UPDATE FROM THE RUN FOR {STALE_S + 5:.0f} s" in out
    assert "live view ok" in out


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_viewer_that_stops_taking_data_is_dropped_and_never_blocks(tmp_path: Path) -> None:
    """A frozen web viewer server (SIGSTOP): the SDK would block the session once its send
    queue filled (~60 MB), and its flush and disconnect wait for ever. The probe sees the
    link stall, the dashboard stops sending to it and closes without touching it; the .rrd
    beside it keeps everything."""
    from daq.live import dashboard
    from daq.live.sinks import SinkSpec, open_sinks

    opened = open_sinks(SinkSpec(web=True, grpc_port=free_port(), web_port=free_port(),
                                 memory_limit="64MiB"))
    assert opened.warnings == []
    server = opened.owned[0]
    # should the dashboard miss the stall, the SDK's full queue would block this test: wake
    # the server up after a while so that it fails instead of hanging
    rescue = threading.Timer(15.0, lambda: os.killpg(server.pid, signal.SIGCONT))
    rescue.start()
    try:
        view = rr.RecordingStream("wbv-test")
        view.set_sinks(*opened.sinks)
        arc = archive_recording("wbv-test", view.get_recording_id())
        arc.set_sinks(rr.FileSink(str(tmp_path / "a.rrd")))
        probe = LinkProbe(view, period_s=0.1, timeout_s=0.3).start()
        stall, dashboard.STALL_S = dashboard.STALL_S, 1.0
        try:
            dash = Dashboard(view, archive=arc, link_lag=lambda: probe.lag_s)
            os.killpg(server.pid, signal.SIGSTOP)
            noise = np.random.default_rng(0).random(5_000)
            deadline = time.monotonic() + 12.0
            k = 0
            while dash.viewing and time.monotonic() < deadline:
                # a flood on the same stream (~8 MB/s) fills the socket buffers that take
                # small amounts even from a stopped server, well before the SDK's queue
                view.send_columns("/flood", indexes=[rr.TimeColumn(
                    "time", duration=np.arange(k, k + noise.size) * 1e-3)],
                    columns=rr.Scalars.columns(scalars=noise))
                k += noise.size
                dash(Health("seat", k * 1_000_000, 1600.0, 1600.0, k, 0, 0, 0, True))
                time.sleep(0.01)  # a pace for the flood, not a wait for a result
            assert not dash.viewing
            dash(Event(k * 1_000_000 + 1, "note", message="after the stall"))
            started = time.monotonic()
            dash.close()
            assert time.monotonic() - started < 7.0  # the archive's flush, not a hang
        finally:
            dashboard.STALL_S = stall
            probe.stop()
        assert len(dash.warnings) == 1
        assert "has taken no data" in dash.warnings[0]
        assert "live view stopped, the session and its .rrd file go on" in dash.warnings[0]
    finally:
        rescue.cancel()
        os.killpg(server.pid, signal.SIGCONT)
        opened.close()
    _, texts = read_rrd(tmp_path / "a.rrd", "/events").column("/events", "TextLog:text")
    assert texts[-1].endswith("note — after the stall")


def test_open_dashboard_counts_the_plan(tmp_path: Path) -> None:
    path = tmp_path / "p.rrd"
    dash = open_dashboard(LiveOptions(save=path), echo=lambda s: None, plan=PLAN,
                          done={"t000"})
    assert dash is not None
    dash.close()
    _, texts = read_rrd(path).column("/trial/current", "TextDocument:text")
    assert texts[0].startswith("# Waiting for the first trial\n## Next: Trial 2 of 2 · a1")
    assert "1 of 2 done" in texts[0]
