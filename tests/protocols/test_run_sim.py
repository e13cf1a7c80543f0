"""`daq run` end to end on the simulated rig: the recorded file, resume, sensor disconnect,
full disk, kill -9."""

from __future__ import annotations

import errno
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

import numpy as np
import pytest
from typer.testing import CliRunner

import daq.session
from daq.cli import app
from daq.cli.wiring import make_rig
from daq.clock import SimulatedClock
from daq.session import SessionWriteError, SessionWriter, open_session
from daq.stream import Bus, Event, SampleBatch, StreamItem
from protocols.definition import expand_plan, parse_protocol
from protocols.exciter import SimExciter
from protocols.interfaces import Command, RunStatus
from protocols.operator import Cue, ScriptedOperator
from protocols.runner import Runner
from protocols.states import State

SHORT = """
[protocol]
name = "short"
frequencies_hz = [3.0, 4.0]
repeats = 1
hold_s = 4.0
rest_s = 1.0
settle_s = 1.0
amplitude_mm = 3.0
[postures.a0]
instruction = "Sit upright."
"""
IDS = ["a0-3.00hz-r1", "a0-4.00hz-r1"]


@pytest.fixture
def short(tmp_path: Path) -> Path:
    p = tmp_path / "short.toml"
    p.write_text(SHORT)
    return p


def sim_runner(operator: ScriptedOperator, writer: Any = None,
               items: list[StreamItem] | None = None,
               max_tick_s: float | None = None) -> tuple[Runner, Any, Any]:
    proto = parse_protocol(SHORT)
    clock = SimulatedClock()
    rig, world = make_rig("sim", clock, rate_hz=400.0)  # a lower rate keeps these tests quick
    bus = Bus()
    if writer is not None:
        bus.subscribe(writer, critical=True)
    if items is not None:
        bus.subscribe(items.append)
    assert world is not None
    runner = Runner(proto, expand_plan(proto, "S01"), rig, bus, clock, SimExciter(world.motor),
                    operator, on_prompt=lambda t: world.set_posture(t.posture),
                    tick_s=0.1, max_tick_s=max_tick_s)
    return runner, rig, world


def check_no_gaps(path: Path, rate_hz: float = 1600.0) -> dict[str, int]:
    s = open_session(path)
    counts = {}
    for p in ("forehead", "backhead", "seat", "plate"):
        t = s.samples(p).t_ns
        assert len(t) > 0
        dt = np.diff(t) / 1e9
        assert dt.max() < 3.0 / rate_hz, f"{p}: gap of {dt.max():.4f} s"
        counts[p] = len(t)
    return counts


def test_fast_run_records_a_complete_session(short: Path, tmp_path: Path) -> None:
    out = tmp_path / "s.mcap"
    res = CliRunner().invoke(app, ["run", str(short), "--rig", "sim", "--subject", "S07",
                                   "--fast", "--out", str(out), "--operator", "op1",
                                   "--age", "28", "--mass", "78.5", "--height", "1.78"])
    assert res.exit_code == 0, res.output
    assert "2 of 2 trials completed" in res.output
    assert "trials: 2 completed; every planned trial is done" in res.output
    assert f"analyze {out} --out out/s" in res.output
    assert "--resume" not in res.output
    s = open_session(out)
    assert not s.truncated
    assert [(t.trial_id, t.status) for t in s.trials()] == [(i, "completed") for i in IDS]
    for name in ("session", "subject", "rig", "protocol", "software", "simulation"):
        assert name in s.metadata, name
    assert s.metadata["subject"] == {"id": "S07", "age_years": "28", "mass_kg": "78.5",
                                     "height_m": "1.78"}
    assert s.metadata["session"]["operator"] == "op1"
    assert s.metadata["protocol"]["text"] == SHORT
    assert s.attachments["protocol.toml"].decode() == SHORT
    counts = check_no_gaps(out)
    end = max(e.t_ns for e in s.events) / 1e9
    for n in counts.values():
        assert n >= 1600 * (end - 0.5)  # every sample of the session, zero lost
    health = [h for h in s.health if h.placement == "seat"]
    assert health
    assert health[-1].suspected_drops == 0
    kinds = [e.kind for e in s.events]
    assert kinds.count("exposure") >= 2 * 4


def test_resume_keeps_completed_and_runs_the_rest(short: Path, tmp_path: Path) -> None:
    path = tmp_path / "cut.mcap"
    writer = SessionWriter(path, fsync=False)
    op = ScriptedOperator([Cue(Command("abort", "power cut"), State.HOLDING, IDS[1], 1.0)])
    runner, rig, _world = sim_runner(op, writer)
    writer.add_metadata("subject", {"id": "S01"})
    res = runner.run()
    writer.close()
    rig.close()
    assert res.state == State.ABORTED
    before = open_session(path)
    kept = [t for t in before.trials() if t.status == "completed"]
    assert [t.trial_id for t in kept] == [IDS[0]]
    n_before = len(before.samples("seat").t_ns)

    result = CliRunner().invoke(app, ["run", str(short), "--rig", "sim", "--subject", "S01",
                                      "--fast", "--resume", str(path)])
    assert result.exit_code == 0, result.output
    assert not (tmp_path / "cut.mcap.resumed.mcap").exists()
    assert f"session file {path} (" in result.output  # the final file, not its temporary
    assert "trials: 2 completed; every planned trial is done" in result.output
    s = open_session(path)
    trials = s.trials()
    assert sorted(t.trial_id for t in trials if t.status == "completed") == IDS
    assert len([t.trial_id for t in trials]) == len({t.trial_id for t in trials}) == 2
    first = next(t for t in trials if t.trial_id == IDS[0])
    assert (first.start_ns, first.end_ns) == (kept[0].start_ns, kept[0].end_ns)
    assert s.metadata["session"]["kept_trials"] == "1"
    seat = s.samples("seat").t_ns
    assert len(seat) > n_before // 3
    assert np.all(np.diff(seat) > 0)
    # the interrupted file is kept beside it, renamed and unchanged, and the output says so
    kept_as = tmp_path / "cut.before-resume.mcap"
    assert f"the interrupted file is kept as {kept_as}" in result.output
    assert open_session(kept_as).trials() == before.trials()
    # what it did not copy (the rest after the kept trial) is not lost samples
    assert s.metadata["resume"]["trials"] == IDS[0]
    for p in s.placements:
        st = s.sensor_stats[p]
        assert st.lost_samples == 0, p  # (the rate: the first part ran at 400 Hz)
    assert not s.losses


def _interrupted(tmp_path: Path, name: str = "cut.mcap") -> Path:
    """A session of SHORT whose second trial was aborted (the first one is kept)."""
    path = tmp_path / name
    writer = SessionWriter(path, fsync=False)
    op = ScriptedOperator([Cue(Command("abort", "power cut"), State.HOLDING, IDS[1], 1.0)])
    runner, rig, _world = sim_runner(op, writer)
    writer.add_metadata("subject", {"id": "S01"})
    runner.run()
    writer.close()
    rig.close()
    return path


def test_resume_of_a_damaged_killed_file_keeps_every_readable_trial(
        short: Path, tmp_path: Path) -> None:
    # issue 14: a killed file with one flipped bit in a raw chunk was replaced by one
    # holding fewer trials. Now the damaged chunk costs its raw bytes only.
    from mcap.reader import make_reader

    path = _interrupted(tmp_path)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    raw = {c.id for c in summary.channels.values() if c.topic.startswith("/raw/")}
    first = open_session(path).trials()[0]
    victim = next(ci for ci in summary.chunk_indexes if set(ci.message_index_offsets) <= raw
                  and first.start_ns < ci.message_start_time < first.end_ns)
    data = bytearray(path.read_bytes())
    data[victim.chunk_start_offset + victim.chunk_length // 2] ^= 0x04
    killed = bytes(data[: len(data) - 300])  # and the footer cut off, as by kill -9
    path.write_bytes(killed)
    before = open_session(path)
    assert before.damaged
    assert before.truncated
    assert [t.trial_id for t in before.trials() if t.status == "completed"] == [IDS[0]]
    res = CliRunner().invoke(app, ["run", str(short), "--rig", "sim", "--subject", "S01",
                                   "--fast", "--resume", str(path)])
    assert res.exit_code == 0, res.output
    assert "is damaged; its readable parts are kept" in res.output
    s = open_session(path)
    assert sorted(t.trial_id for t in s.trials() if t.status == "completed") == IDS
    assert (tmp_path / "cut.before-resume.mcap").read_bytes() == killed
    lost = {x.topic for x in s.losses}
    assert lost
    assert all(t.startswith("/raw/") for t in lost)
    assert all(s.sensor_stats[p].lost_samples == 0 for p in s.placements)


def test_resume_that_would_keep_less_fails_loudly_and_replaces_nothing(
        short: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from daq.session import writer as writer_module

    path = _interrupted(tmp_path)
    before = path.read_bytes()
    real = writer_module.SessionWriter._copy

    def lossy(self: Any, session: Any, select: Any, result: Any) -> None:
        # a copy that drops some messages, as a bug or a bad disk might
        def select_less(m: Any) -> tuple[bool, Any]:
            keep, seq = select(m)
            return keep and (m.log_time // 1_000_000) % 10 != 3, seq
        real(self, session, select_less, result)

    monkeypatch.setattr(writer_module.SessionWriter, "_copy", lossy)
    res = CliRunner().invoke(app, ["run", str(short), "--rig", "sim", "--subject", "S01",
                                   "--fast", "--resume", str(path)])
    assert res.exit_code == 1, res.output
    assert "does not hold every trial it copied" in res.output
    assert f"{path} is unchanged" in res.output
    assert path.read_bytes() == before
    assert (tmp_path / "cut.resumed.mcap").exists()  # the new file is kept for a look


def test_no_command_overwrites_a_session_without_force(short: Path, tmp_path: Path) -> None:
    a = _interrupted(tmp_path, "a.mcap")
    b = _interrupted(tmp_path, "b.mcap")
    b_bytes = b.read_bytes()
    runner = CliRunner()
    for args in (["run", str(short), "--rig", "sim", "--subject", "S01", "--fast",
                  "--out", str(b)],
                 ["run", str(short), "--rig", "sim", "--subject", "S01", "--fast",
                  "--resume", str(a), "--out", str(b)],
                 ["record", "sim", "--fast", "--duration", "1", "--out", str(b)],
                 ["recover", str(a), "--out", str(b)]):
        res = runner.invoke(app, args)
        assert res.exit_code == 2, (args, res.output)
        assert "exists" in res.output
        assert "--force" in res.output
        assert b.read_bytes() == b_bytes
    res = runner.invoke(app, ["recover", str(a), "--out", str(b), "--force"])
    assert res.exit_code == 0, res.output
    assert b.read_bytes() != b_bytes
    assert "is unchanged" in res.output


def test_resume_of_other_subject_or_bad_file_exits_2(short: Path, tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    res = CliRunner().invoke(app, ["run", str(short), "--rig", "sim", "--subject", "S01",
                                   "--fast", "--resume", str(junk)])
    assert res.exit_code == 2
    assert "Traceback" not in res.output
    assert res.output.startswith("error: --resume")
    assert junk.read_bytes() == b"not an mcap file at all"


def test_disconnect_mid_hold_is_survived(tmp_path: Path) -> None:
    class Injector(ScriptedOperator):
        def update(self, status: RunStatus) -> None:
            t = status.trial
            if (status.state == State.HOLDING and t is not None and t.trial_id == IDS[1]
                    and not injected and status.countdown_s < 2.0):
                injected.append(status.t_ns)
                world.inject("disconnect", "forehead", duration_s=1.5)
            super().update(status)

    injected: list[int] = []
    path = tmp_path / "d.mcap"
    writer = SessionWriter(path, fsync=False)
    items: list[StreamItem] = []
    op = Injector([])
    runner, rig, world = sim_runner(op, writer, items)
    res = runner.run()
    writer.close()
    rig.close()
    assert injected
    assert res.state == State.DONE
    outcomes = [(o.trial_id, o.outcome) for o in res.outcomes]
    assert outcomes == [(IDS[0], "completed"), (IDS[1], "invalid"), (IDS[1], "completed")]
    bad = next(o for o in res.outcomes if o.outcome == "invalid")
    assert "forehead" in bad.reason
    assert any("Redo" in q for q in op.questions)
    s = open_session(path)
    assert [(t.trial_id, t.status) for t in s.trials()] == outcomes
    # nothing recorded is lost: every published sample is in the file
    for p in ("forehead", "seat"):
        published = sum(len(i) for i in items if isinstance(i, SampleBatch) and i.placement == p)
        assert len(s.samples(p).t_ns) == published
    fh = s.samples("forehead").t_ns
    assert np.any(np.diff(fh) > 1e9)  # the disconnect shows as a gap, not invented samples


def _phases(items: list[StreamItem]) -> list[tuple[str, str | None, int, Any]]:
    return [(i.kind, i.trial_id, i.t_ns, i.extra.get("duration_s")) for i in items
            if isinstance(i, Event) and i.kind in ("prompt", "settle", "hold_start", "hold_end",
                                                   "rest")]


def test_long_steps_keep_the_timing_exact_and_the_batches_short() -> None:
    """Up to 1 s per step on the simulated clock: phases end on the ns, batches stay <= 100 ms,
    every sample arrives, and far fewer polls are made than at 100 ms."""
    runs = {}
    for max_tick in (None, 1.0):
        items: list[StreamItem] = []
        runner, rig, _world = sim_runner(ScriptedOperator([]), items=items, max_tick_s=max_tick)
        polls = 0
        poll = rig.poll

        def counted(timeout_s: float = 0.0, _poll: Any = poll) -> list[StreamItem]:
            nonlocal polls
            polls += 1
            return list(_poll(timeout_s))

        rig.poll = counted
        res = runner.run()
        rig.close()
        assert res.state == State.DONE
        assert len(res.completed) == 2
        runs[max_tick] = (items, polls)
    items, polls = runs[1.0]
    assert polls * 4 < runs[None][1]
    ev = _phases(items)
    by = {(k, tid): (t, d) for k, tid, t, d in ev}
    proto = parse_protocol(SHORT)
    for tid in IDS:
        settle, hold, end = by["settle", tid][0], by["hold_start", tid][0], by["hold_end", tid][0]
        assert hold - settle == round(proto.settle_s * 1e9)
        assert end - settle == round(proto.hold_s * 1e9)
    assert by["prompt", IDS[1]][0] - by["rest", IDS[0]][0] == round(proto.rest_s * 1e9)
    # the steps land on deadlines, so no phase ends later than with 100 ms polls
    assert ev[-1][2] <= _phases(runs[None][0])[-1][2]
    for p in ("forehead", "backhead", "seat", "plate"):
        batches = [i for i in items if isinstance(i, SampleBatch) and i.placement == p]
        spans = np.array([len(b) for b in batches[:-1]]) / 400.0
        assert spans.max() <= 0.1 + 1e-9
        assert spans.min() >= 0.01
        t = np.concatenate([b.t_ns for b in batches])
        assert np.diff(t).max() < 3e9 / 400  # no gap: every sample was delivered
        assert [b.first_index for b in batches] == list(
            np.cumsum([0] + [len(b) for b in batches[:-1]]))


def test_phase_events_say_how_long_they_last() -> None:
    items: list[StreamItem] = []
    runner, rig, _world = sim_runner(ScriptedOperator([]), items=items, max_tick_s=1.0)
    runner.run()
    rig.close()
    proto = parse_protocol(SHORT)
    got = {(k, tid): d for k, tid, _, d in _phases(items) if k != "hold_end"}
    assert got["settle", IDS[0]] == proto.settle_s
    assert got["hold_start", IDS[0]] == proto.hold_s - proto.settle_s
    assert got["rest", IDS[0]] == proto.rest_s
    # a prompt lasts at least the frequency-lock window: 2 s, or 3 periods of the drive
    assert got["prompt", IDS[0]] == max(2.0, 3 / 3.0)
    assert all(isinstance(d, float) and d > 0 for d in got.values())


def test_rate_option_sets_the_simulated_rate(short: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.mcap"
    res = CliRunner().invoke(app, ["run", str(short), "--rig", "sim", "--subject", "S01",
                                   "--fast", "--rate", "200", "--out", str(out)])
    assert res.exit_code == 0, res.output
    s = open_session(out)
    assert s.metadata["rig"]["seat.configured_hz"] == "200"
    t = s.samples("seat").t_ns
    assert (len(t) - 1) / ((t[-1] - t[0]) / 1e9) == pytest.approx(200, rel=1e-3)
    check_no_gaps(out, rate_hz=200)


def test_rate_option_is_for_the_simulated_rig_only(short: Path, tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text("".join(f'[sensors.{p}]\nurl = "sim://{p}"\n'
                           for p in ("forehead", "backhead", "seat", "plate")))
    for args in (["--rig", str(rig), "--rate", "200"], ["--rig", "sim", "--rate", "0"],
                 ["--rig", "sim", "--rate", "fast"]):
        res = CliRunner().invoke(app, ["run", str(short), "--subject", "S01", "--yes",
                                       "--out", str(tmp_path / "x.mcap"), *args])
        assert res.exit_code == 2, (args, res.output)
        assert "Traceback" not in res.output
        assert "--rate" in res.output
    assert not (tmp_path / "x.mcap").exists()


class FullDisk:
    """A file that fails with ENOSPC once ``limit`` bytes were written."""

    def __init__(self, path: Path, limit: int) -> None:
        self.f: IO[bytes] = open(path, "wb")  # noqa: SIM115
        self.name = str(path)
        self.limit = limit

    def write(self, data: bytes) -> int:
        if self.f.tell() + len(data) > self.limit:
            raise OSError(errno.ENOSPC, "No space left on device")
        return self.f.write(data)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.f, name)


def test_full_disk_stops_cleanly(short: Path, tmp_path: Path,
                                 monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "full.mcap"
    real = SessionWriter

    def limited(p: Any, **kw: Any) -> SessionWriter:
        return real(FullDisk(Path(p), 300_000), **kw)  # well below the 2-trial session

    monkeypatch.setattr(daq.session, "SessionWriter", limited)
    res = CliRunner().invoke(app, ["run", str(short), "--rig", "sim", "--subject", "S01",
                                   "--fast", "--out", str(path)])
    assert res.exit_code == 1, res.output
    assert "Traceback" not in res.output
    assert "error: recording stopped: disk full" in res.output
    s = open_session(path)
    assert s.truncated
    assert len(s.samples("seat").t_ns) > 1600  # readable up to the last complete chunk
    assert s.metadata["subject"]["id"] == "S01"


def test_resume_failing_midway_leaves_the_input_untouched(
        short: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "in.mcap"
    writer = SessionWriter(path, fsync=False)
    op = ScriptedOperator([Cue(Command("abort", "stop"), State.PROMPTING, IDS[1])])
    runner, rig, _world = sim_runner(op, writer)
    runner.run()
    writer.close()
    rig.close()
    before = path.read_bytes()
    real = SessionWriter
    monkeypatch.setattr(daq.session, "SessionWriter",
                        lambda p, **kw: real(FullDisk(Path(p), 400_000), **kw))
    res = CliRunner().invoke(app, ["run", str(short), "--rig", "sim", "--subject", "S01",
                                   "--fast", "--resume", str(path)])
    assert res.exit_code == 1
    assert "unchanged" in res.output
    assert path.read_bytes() == before


def test_full_disk_stops_the_plate(tmp_path: Path) -> None:
    disk = FullDisk(tmp_path / "f.mcap", 300_000)
    writer = SessionWriter(disk, fsync=False)
    runner, rig, world = sim_runner(ScriptedOperator([]), writer)
    with pytest.raises(SessionWriteError, match="disk full"):
        runner.run()
    assert not world.motor.running
    rig.close()
    disk.f.close()
    assert open_session(tmp_path / "f.mcap").truncated


@pytest.mark.slow
def test_kill_9_then_resume(tmp_path: Path) -> None:
    rnd = random.Random(os.getpid())
    out = tmp_path / "k.mcap"
    cmd = [sys.executable, "-m", "daq", "run", "demo", "--rig", "sim", "--subject", "S02",
           "--fast", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=tmp_path)
    assert proc.stdout is not None
    want = rnd.randint(2, 6)
    lines: list[str] = []
    deadline = time.monotonic() + 240
    while len(lines) < want and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith("["):
            lines.append(line)
    # a random moment after that trial: poll the file growing, then kill
    size0 = out.stat().st_size
    grow = rnd.randint(1, 2_000_000)
    while out.stat().st_size < size0 + grow and time.monotonic() < deadline \
            and proc.poll() is None:
        time.sleep(0.01)  # waiting on another process's output; nothing to poll on
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert len(lines) == want, lines
    s = open_session(out)
    assert s.truncated
    parsed = [re.match(r"\[\s*([\d.]+) s\] (\S+) (\S+)", ln) for ln in lines]
    assert all(parsed), lines
    reported = [m.group(2) for m in parsed if m]
    got = {t.trial_id: t for t in s.trials()}
    for tid in reported:
        assert got[tid].status == "completed"
    last_reported_s = float(parsed[-1].group(1)) if parsed[-1] else 0.0
    seat = s.samples("seat").t_ns
    assert seat[-1] / 1e9 >= last_reported_s - 1.0  # at most about 1 s lost

    res = subprocess.run([*cmd[:-2], "--resume", str(out)], capture_output=True, text=True,
                         cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr
    done = open_session(out)
    assert not done.truncated
    trials = done.trials()
    completed = [t.trial_id for t in trials if t.status == "completed"]
    assert len(completed) == len(set(completed)) == 36


@pytest.mark.slow
@pytest.mark.timeout(900)  # ~2.5 min alone here; its speed is the benchmark's to judge
def test_full_paper_study_fast(tmp_path: Path) -> None:
    """108 trials, about 3 h of session time, on the simulated rig: size, zero loss.

    Its speed (issue 4: under 2 minutes) is judged by tests/benchmarks/test_bench_full_study.py,
    not here: the figure printed below is for information.
    """
    out = tmp_path / "paper.mcap"
    t0, c0 = time.perf_counter(), time.process_time()
    res = CliRunner().invoke(app, ["run", "paper", "--rig", "sim:3", "--subject", "S03",
                                   "--fast", "--out", str(out)])
    wall_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    assert res.exit_code == 0, res.output[-2000:]
    s = open_session(out)
    trials = s.trials()
    assert len(trials) == 108
    assert all(t.status == "completed" for t in trials)
    session_s = (max(e.t_ns for e in s.events) - min(e.t_ns for e in s.events)) / 1e9
    counts = check_no_gaps(out)
    for p, n in counts.items():
        assert n >= 1600 * (session_s - 0.5), p
        last = [h for h in s.health if h.placement == p][-1]
        assert last.suspected_drops == 0, p
        assert last.checksum_errors == 0, p
    mb_per_h = out.stat().st_size / 1e6 / (session_s / 3600)
    print(f"\nfull study: {session_s / 3600:.2f} h of session in {wall_s:.0f} s wall "
          f"({cpu_s:.0f} s CPU), {mb_per_h:.0f} MB per hour of session")
    assert 150 < mb_per_h < 170  # the README's figure: about 156 MB per hour


@pytest.mark.slow
def test_pty_device_disconnect_mid_hold(tmp_path: Path) -> None:
    """Real serial path: four `daq sim-device` ptys; the back-of-head one closes its port."""
    from daq.clock import SystemClock
    from daq.rig import load_rig
    from protocols.exciter import ManualExciter

    procs: list[subprocess.Popen[str]] = []
    rig_toml = "rate_hz = 200.0\n"
    try:
        for p in ("forehead", "backhead", "seat", "plate"):
            args = [sys.executable, "-m", "daq", "sim-device", "--placement", p, "--rate", "200",
                    "--frequency", "3"]
            proc = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
            procs.append(proc)
            assert proc.stdout is not None
            dev = proc.stdout.readline().strip()
            assert dev.startswith("/dev/"), dev
            rig_toml += f'[sensors.{p}]\nurl = "serial://{dev}?baud=921600"\n'
        (tmp_path / "rig.toml").write_text(rig_toml)
        clock = SystemClock()
        rig = load_rig(str(tmp_path / "rig.toml"), clock)
        proto = parse_protocol(SHORT.replace("[3.0, 4.0]", "[3.0]").replace(
            "repeats = 1", "repeats = 4"))
        path = tmp_path / "pty.mcap"
        writer = SessionWriter(path)
        bus = Bus()
        bus.subscribe(writer, critical=True)

        class ClosePort(ScriptedOperator):
            def update(self, status: RunStatus) -> None:
                if status.state == State.HOLDING and status.trial is not None and \
                        status.trial.repeat == 2 and procs[1].poll() is None:
                    procs[1].terminate()  # the backhead device closes its port mid-hold
                super().update(status)

        op = ClosePort([])
        runner = Runner(proto, expand_plan(proto, "S01"), rig, bus, clock, ManualExciter(), op,
                        reconnect_timeout_s=2.0)
        res = runner.run()
        writer.close()
        rig.close()
    finally:
        for proc in procs:
            proc.terminate()
            proc.wait(timeout=10)
    assert res.outcomes[0].outcome == "completed"
    invalid = [o for o in res.outcomes if o.outcome == "invalid"]
    assert [o.repeat for o in invalid] == [2], res.outcomes
    assert "backhead" in invalid[0].reason
    # the device never comes back: --yes does not keep waiting, the session ends cleanly
    assert res.state == State.ABORTED
    assert "backhead" in res.message
    s = open_session(path)
    assert not s.truncated
    assert [t.status for t in s.trials()][: len(res.outcomes)] == [o.outcome for o in
                                                                     res.outcomes]
    assert len(s.samples("seat").t_ns) > 200 * 5


EXPOSURE = """
[protocol]
name = "exposure"
frequencies_hz = [3.0, 4.0, 4.5, 5.0]
repeats = 1
hold_s = 6.0
rest_s = 2.0
settle_s = 1.0
amplitude_mm = 3.0
[postures.a0]
instruction = "Sit upright."
"""


def test_guard_counts_every_second_and_resume_carries_it(tmp_path: Path) -> None:
    """A run with a skip, a redo and an abort (each mid-hold): the guard's total, counted on
    line over every seat sample whatever the runner's state, equals the VDV of the whole seat
    record weighted after the fact within 1 %; ``--resume`` carries it over."""
    from analysis.trials import analyze_session

    ids = ["a0-3.00hz-r1", "a0-4.00hz-r1", "a0-4.50hz-r1", "a0-5.00hz-r1"]
    proto_file = tmp_path / "exposure.toml"
    proto_file.write_text(EXPOSURE)
    proto = parse_protocol(EXPOSURE)
    path = tmp_path / "cut.mcap"
    writer = SessionWriter(path, fsync=False)
    writer.add_metadata("subject", {"id": "S01"})
    op = ScriptedOperator([Cue(Command("skip", "too much"), State.HOLDING, ids[1], 2.0),
                           Cue(Command("redo"), State.HOLDING, ids[2], 2.0),
                           Cue(Command("abort", "the subject asked"), State.HOLDING, ids[3],
                               2.0)])
    clock = SimulatedClock()
    rig, world = make_rig("sim", clock, rate_hz=400.0)
    assert world is not None
    bus = Bus()
    bus.subscribe(writer, critical=True)
    runner = Runner(proto, expand_plan(proto, "S01"), rig, bus, clock, SimExciter(world.motor),
                    op, on_prompt=lambda t: world.set_posture(t.posture), tick_s=0.1,
                    max_tick_s=1.0)
    res = runner.run()
    writer.close()
    rig.close()
    assert [(o.trial_id, o.outcome) for o in res.outcomes] == [
        (ids[0], "completed"), (ids[1], "skipped"), (ids[2], "invalid"), (ids[2], "completed"),
        (ids[3], "aborted")]
    an = analyze_session(str(path))
    ex = an.exposure
    assert ex is not None
    assert res.vdv_total_m_s175 == pytest.approx(ex.total, rel=0.01)
    # and per trial, no filter start-up: the seat's crest factor where noise is negligible
    assert [r.frequency_hz for r in an.usable()] == [3.0, 4.5]
    for r in an.usable():
        assert r.seat_crest == pytest.approx(np.sqrt(2), rel=0.02)
    assert ex.guard == pytest.approx(res.vdv_total_m_s175, abs=1e-4)  # its last reading
    # the holds that count for the curves are not all of it: ramps, lock and settle, the
    # skipped, redone and aborted holds
    assert ex.holds_completed < ex.holds < ex.total
    assert ex.share_pct(ex.outside_holds) > 5

    out = CliRunner().invoke(app, ["run", str(proto_file), "--rig", "sim", "--subject", "S01",
                                   "--fast", "--rate", "400", "--resume", str(path)])
    assert out.exit_code == 0, out.output
    s = open_session(path)
    carried = float(s.metadata["session"]["exposure_carried_vdv_m_s175"])
    assert carried == pytest.approx(res.vdv_total_m_s175, abs=1e-4)
    start = next(e.t_ns for e in s.events if e.kind == "session_start")  # the resumed run's
    totals = [e.extra["vdv_total_m_s175"] for e in s.events if e.kind == "exposure"
              and e.t_ns >= start]
    assert min(totals) == pytest.approx(carried, abs=1e-4)  # the resumed run starts from it
    again = analyze_session(str(path)).exposure
    assert again is not None
    assert again.carried == pytest.approx(carried, abs=1e-4)
    assert again.guard > carried
