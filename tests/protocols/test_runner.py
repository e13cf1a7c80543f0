"""The runner's state machine and operator flow on a small synthetic rig (tests/protocols/fakes)."""

from __future__ import annotations

import itertools
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from daq.clock import SimulatedClock
from daq.session import SessionWriter, open_session
from daq.stream import Bus, Event, StreamItem
from protocols.definition import expand_plan, parse_protocol
from protocols.interfaces import Command, RunResult, RunStatus
from protocols.operator import AutoOperator, Cue, ScriptedOperator, parse_command
from protocols.runner import Runner
from protocols.states import TRANSITIONS, IllegalTransitionError, State

from .fakes import FakeExciter, FakeRig

TEXT = """
[protocol]
name = "unit"
frequencies_hz = [2.0, 4.0]
repeats = 1
hold_s = 6.0
rest_s = 3.0
settle_s = 1.0
amplitude_mm = 3.0
lock_timeout_s = 5.0
{extra}
[postures.a0]
instruction = "Sit upright."
[postures.a1]
instruction = "Head on the support."
{a1}
{exposure}
"""
IDS = ["a0-2.00hz-r1", "a0-4.00hz-r1", "a1-2.00hz-r1", "a1-4.00hz-r1"]
TRIAL_KINDS = {"prompt", "settle", "hold_start", "hold_end", "trial_end", "rest", "skip",
               "redo", "pause", "resume", "abort", "note", "warning", "exposure", "override"}


class Run:
    def __init__(self, *, extra: str = "", a1: str = "", exposure: str = "",
                 operator: AutoOperator | None = None, offset_hz: float = 0.0,
                 writer: SessionWriter | None = None) -> None:
        self.protocol = parse_protocol(TEXT.format(extra=extra, a1=a1, exposure=exposure))
        self.plan = expand_plan(self.protocol, "S01")
        self.clock = SimulatedClock()
        self.exciter = FakeExciter(offset_hz)
        self.rig = FakeRig(self.clock, self.exciter)
        self.bus = Bus()
        self.items: list[StreamItem] = []
        if writer is not None:
            self.bus.subscribe(writer, critical=True)
        self.bus.subscribe(self.items.append)
        self.operator = operator or AutoOperator()
        self.runner = Runner(self.protocol, self.plan, self.rig, self.bus, self.clock,
                             self.exciter, self.operator, reconnect_timeout_s=20.0)

    def run(self) -> RunResult:
        return self.runner.run()

    @property
    def events(self) -> list[Event]:
        return [i for i in self.items if isinstance(i, Event)]

    def flow(self, trial_id: str) -> list[str]:
        return [e.kind for e in self.events if e.trial_id == trial_id and e.kind != "exposure"]

    def outcomes(self) -> list[tuple[str, str | None]]:
        return [(e.trial_id or "", e.outcome) for e in self.events if e.kind == "trial_end"]


def assert_legal(history: list[State]) -> None:
    for a, b in itertools.pairwise(history):
        assert b in TRANSITIONS[a], f"{a} -> {b}"


def test_full_flow_and_event_order() -> None:
    r = Run()
    res = r.run()
    assert res.state == State.DONE
    assert res.completed == IDS
    assert r.flow(IDS[0]) == ["prompt", "settle", "hold_start", "hold_end", "trial_end", "rest"]
    assert r.flow(IDS[-1]) == ["prompt", "settle", "hold_start", "hold_end", "trial_end"]
    kinds = [e.kind for e in r.events]
    assert kinds[0] == "session_start"
    assert kinds[-1] == "session_end"
    assert set(kinds) - {"session_start", "session_end"} <= TRIAL_KINDS
    for e in r.events:
        if e.kind in TRIAL_KINDS - {"override", "exposure"}:
            assert None not in (e.trial_id, e.posture, e.frequency_hz, e.repeat), e
    ev = {(e.trial_id, e.kind): e for e in r.events}
    for tid in IDS:
        # settle -> hold_start is the settle time; hold_start -> hold_end the rest of the hold
        s, h0, h1 = (ev[(tid, k)].t_ns for k in ("settle", "hold_start", "hold_end"))
        assert abs((h0 - s) / 1e9 - 1.0) < 0.06
        assert abs((h1 - s) / 1e9 - 6.0) < 0.06
        assert abs(ev[(tid, "settle")].extra["measured_hz"] - float(tid[3:7])) < 0.1
    rest = ev[(IDS[0], "rest")].t_ns
    assert abs((ev[(IDS[1], "prompt")].t_ns - rest) / 1e9 - 3.0) < 0.06
    assert_legal(res.history)
    assert res.history[:5] == [State.IDLE, State.PROMPTING, State.SETTLING, State.HOLDING,
                               State.RESTING]
    # vibration only between the operator's yes and the end of the hold
    assert [k for k, _ in r.exciter.log] == ["set", "start", "stop"] * 4


def test_exposure_readings_every_second_of_the_session() -> None:
    """The guard reads every second from the first step to the end, in and between trials (a
    trial's readings carry its id, the others none), and its last reading is the run's total."""
    r = Run()
    res = r.run()
    exp = [e for e in r.events if e.kind == "exposure"]
    times = np.array([e.t_ns for e in exp]) / 1e9
    assert times[0] - r.events[0].t_ns / 1e9 <= 0.1
    assert np.diff(times).max() <= 1.0 + 0.06
    totals = [e.extra["vdv_total_m_s175"] for e in exp]
    assert totals == sorted(totals)
    assert totals[-1] == pytest.approx(res.vdv_total_m_s175, abs=1e-4)
    assert totals[-1] > 0
    assert {e.trial_id for e in exp} == {*IDS, None}
    rests = [e for e in exp if e.trial_id is None]
    assert rests
    assert all(e.posture is None for e in rests)
    assert {"vdv_trial", "action_value_m_s175", "limit_value_m_s175"} <= set(exp[0].extra)


def test_illegal_transition_raises() -> None:
    r = Run()
    with pytest.raises(IllegalTransitionError):
        r.runner._goto(State.HOLDING)  # idle -> holding skips the prompt and lock


def test_skip_acts_at_once_and_moves_on() -> None:
    op = ScriptedOperator([Cue(Command("skip", "too painful"), State.HOLDING, IDS[1], 1.0)])
    r = Run(operator=op)
    res = r.run()
    assert r.outcomes() == [(IDS[0], "completed"), (IDS[1], "skipped"), (IDS[2], "completed"),
                            (IDS[3], "completed")]
    cue = op.cues[0]
    assert cue.fired_at_ns is not None
    stops = [e for e in r.events if e.kind == "skip" and e.trial_id == IDS[1]]
    assert stops[0].message == "too painful"
    # at once: the next tick (50 ms)
    assert stops[0].t_ns - cue.fired_at_ns <= 60_000_000
    assert r.flow(IDS[1])[-2:] == ["trial_end", "rest"]
    assert res.state == State.DONE


def test_redo_during_hold_repeats_the_trial() -> None:
    op = ScriptedOperator([Cue(Command("redo"), State.HOLDING, IDS[0], 2.0)])
    r = Run(operator=op)
    res = r.run()
    assert r.outcomes()[:2] == [(IDS[0], "invalid"), (IDS[0], "completed")]
    assert res.completed == IDS
    prompts = [e.extra["attempt"] for e in r.events if e.kind == "prompt" and e.trial_id == IDS[0]]
    assert prompts == [1, 2]


def test_pause_in_hold_aborts_trial_and_resume_redoes_it() -> None:
    op = ScriptedOperator([Cue(Command("pause"), State.HOLDING, IDS[2], 1.0),
                           Cue(Command("note", "subject adjusts the belt"), State.PAUSED),
                           Cue(Command("resume"), State.PAUSED, None, 10.0)])
    r = Run(operator=op)
    res = r.run()
    assert (IDS[2], "aborted") in r.outcomes()
    assert res.completed == IDS
    kinds = [e.kind for e in r.events]
    i = kinds.index("pause")
    assert kinds[i:].index("resume") > 0
    notes = [e for e in r.events if e.kind == "note"]
    assert notes[0].message == "subject adjusts the belt"
    paused = [e for e in r.events if e.kind in ("pause", "resume")]
    assert (paused[1].t_ns - paused[0].t_ns) / 1e9 >= 10.0
    assert State.PAUSED in res.history
    assert_legal(res.history)


def test_pause_during_rest_keeps_the_remaining_rest() -> None:
    op = ScriptedOperator([Cue(Command("pause"), State.RESTING, IDS[0], 1.0),
                           Cue(Command("resume"), State.PAUSED, None, 30.0)])
    r = Run(operator=op)
    r.run()
    ev = {(e.trial_id, e.kind): e.t_ns for e in r.events}
    gap = (ev[(IDS[1], "prompt")] - ev[(IDS[0], "rest")]) / 1e9
    assert abs(gap - (3.0 + 30.0)) < 0.2
    assert r.outcomes()[0] == (IDS[0], "completed")


def test_abort_ends_session_with_reason() -> None:
    op = ScriptedOperator([Cue(Command("abort", "subject unwell"), State.SETTLING, IDS[1])])
    r = Run(operator=op)
    res = r.run()
    assert res.state == State.ABORTED
    assert r.outcomes() == [(IDS[0], "completed"), (IDS[1], "aborted")]
    assert r.events[-1].kind == "session_end"
    assert "subject unwell" in r.events[-1].message
    assert not r.exciter.running


def test_posture_limit_confirm_declined_is_skipped() -> None:
    op = ScriptedOperator([], answers=[True, True, True, False])
    r = Run(a1='max_frequency_hz = 3.0\nlimit_reason = "head support hurts"', operator=op)
    r.run()
    assert r.outcomes()[-1] == (IDS[3], "skipped")
    assert "head support hurts" in op.questions[-1]
    end = [e for e in r.events if e.kind == "trial_end"][-1]
    assert end.message == "head support hurts"


def test_planned_skip_is_recorded_without_vibration() -> None:
    r = Run(a1='max_frequency_hz = 3.0\nabove_limit = "skip"\nlimit_reason = "hurts"')
    res = r.run()
    assert r.outcomes()[-1] == (IDS[3], "skipped")
    assert r.flow(IDS[3]) == ["skip", "trial_end"]
    assert res.completed == IDS[:3]
    assert r.flow(IDS[2])[-1] == "trial_end"  # no rest before the planned skip at the end


def test_frequency_lock_failure_is_told_and_skipped() -> None:
    r = Run(offset_hz=0.5)  # the motor runs 0.5 Hz off its setting
    res = r.run()
    assert [o for _, o in r.outcomes()] == ["skipped"] * 4
    warn = [e for e in r.events if e.kind == "warning" and e.trial_id == IDS[0]]
    assert "frequency lock failed" in warn[0].message
    assert "2.50 Hz" in warn[0].message
    assert "settle" not in r.flow(IDS[0])
    prompt, fail = (next(e.t_ns for e in r.events if e.trial_id == IDS[0] and e.kind == k)
                    for k in ("prompt", "warning"))
    assert 5.0 <= (fail - prompt) / 1e9 <= 6.0  # the lock timeout
    assert res.state == State.DONE


def test_lock_retry_when_operator_says_yes() -> None:
    op = ScriptedOperator([], answers=[True, True, False])  # start, retry once, then skip
    r = Run(offset_hz=0.5, operator=op)
    r.run()
    warns = [e for e in r.events if e.kind == "warning" and e.trial_id == IDS[0]]
    assert len(warns) == 2
    assert r.outcomes()[0] == (IDS[0], "skipped")


def test_sensor_disconnect_mid_hold_invalidates_then_redoes_once() -> None:
    class Disconnecting(ScriptedOperator):
        def update(self, status: RunStatus) -> None:
            if (status.state == State.HOLDING and status.trial is not None
                    and status.trial.trial_id == IDS[1] and not rig.reconnects
                    and status.countdown_s < 3.0):
                rig.down.add("backhead")
            super().update(status)

    op = Disconnecting([])
    r = Run(operator=op)
    rig = r.rig
    res = r.run()
    assert r.outcomes()[:3] == [(IDS[0], "completed"), (IDS[1], "invalid"),
                                (IDS[1], "completed")]
    bad = next(e for e in r.events if e.kind == "trial_end" and e.outcome == "invalid")
    assert "backhead" in bad.message
    assert rig.reconnects
    assert rig.reconnects[0] == "backhead"
    assert any("Redo" in q for q in op.questions)
    assert res.completed == IDS
    assert_legal(res.history)


def test_exposure_limit_stops_unless_overridden() -> None:
    low = "[exposure]\naction_vdv_m_s175 = 0.5\nlimit_vdv_m_s175 = 1.0"
    r = Run(exposure=low)
    res = r.run()
    assert res.state == State.ABORTED
    assert "exposure limit" in res.message
    kinds = [e.kind for e in r.events]
    assert "warning" in kinds
    assert "override" not in kinds
    assert not r.exciter.running
    op = ScriptedOperator([], answers=[True, True, True])  # start, start, override
    r2 = Run(exposure=low, operator=op)
    res2 = r2.run()
    assert [e.kind for e in r2.events].count("override") == 1
    assert res2.state == State.DONE
    assert res2.completed == IDS


def test_exposure_limit_between_trials_pauses_before_the_plate_starts() -> None:
    """A resumed session already at its limit: the plate does not start; the run pauses at the
    first prompt and asks, and declining the override aborts it."""
    low = "[exposure]\naction_vdv_m_s175 = 0.5\nlimit_vdv_m_s175 = 1.0"
    r = Run(exposure=low, operator=ScriptedOperator([]))  # yes to the prompt, no to go on
    r.runner = Runner(r.protocol, r.plan, r.rig, r.bus, r.clock, r.exciter, r.operator,
                      initial_vdv_m_s175=2.0)
    res = r.run()
    assert res.state == State.ABORTED
    assert "exposure limit: VDV 2.0" in res.message
    assert "start" not in [k for k, _ in r.exciter.log]
    first = next(e for e in r.events if e.kind == "exposure")
    assert first.extra["vdv_total_m_s175"] == 2.0
    assert first.extra["action"] == "limit"
    assert any("Override" in q for q in r.operator.questions)  # type: ignore[attr-defined]


def test_ctrl_c_ends_with_a_complete_file(tmp_path: Path) -> None:
    class CtrlC(AutoOperator):
        def commands(self) -> list[Command]:
            if st and st[-1].state == State.HOLDING and st[-1].trial is not None \
                    and st[-1].trial.trial_id == IDS[1] and st[-1].countdown_s < 2:
                raise KeyboardInterrupt
            return super().commands()

    st: list[RunStatus] = []
    op = CtrlC(on_update=lambda s: st.append(replace(s)))
    path = tmp_path / "s.mcap"
    writer = SessionWriter(path, fsync=False)
    r = Run(operator=op, writer=writer)
    res = r.run()
    writer.close()
    assert res.state == State.ABORTED
    s = open_session(path)
    assert not s.truncated
    got = [(t.trial_id, t.status) for t in s.trials()]
    assert got == [(IDS[0], "completed"), (IDS[1], "aborted")]
    assert len(s.samples("seat").t_ns) == r.rig.delivered // 4


def test_stop_signal_is_data_read_at_the_next_tick(tmp_path: Path) -> None:
    """A stop signal only sets a flag; the loop reads it at its next tick and takes the same
    clean path as Ctrl-C, naming the signal."""
    import os
    import signal

    from daq.cli.stop_signals import StopSignals

    path = tmp_path / "s.mcap"
    writer = SessionWriter(path, fsync=False)
    stop = StopSignals()
    st: list[RunStatus] = []

    def update(s: RunStatus) -> None:
        st.append(replace(s))
        if s.state == State.HOLDING and s.trial is not None and s.trial.trial_id == IDS[1]:
            os.kill(os.getpid(), signal.SIGTERM)  # the handler only records it

    r = Run(operator=AutoOperator(on_update=update), writer=writer)
    r.runner.stop_requested = stop.requested
    with stop:
        res = r.run()
    writer.close()
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # put back on exit
    assert res.state == State.ABORTED
    assert res.interrupted_by == "SIGTERM"
    assert res.message == "aborted: interrupted by SIGTERM"
    s = open_session(path)
    assert not s.truncated
    assert [(t.trial_id, t.status) for t in s.trials()] == [(IDS[0], "completed"),
                                                            (IDS[1], "aborted")]


def test_second_ctrl_c_forces_out() -> None:
    """The first Ctrl-C is a request; a second one before it was taken raises at once."""
    import os
    import signal

    from daq.cli.stop_signals import StopSignals

    with StopSignals() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.requested() == "Ctrl-C"
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_parse_command() -> None:
    assert parse_command("s too painful") == Command("skip", "too painful")
    assert parse_command("n") == Command("no")
    assert parse_command("n subject coughed") == Command("note", "subject coughed")
    assert parse_command("a  unwell ") == Command("abort", "unwell")
    assert parse_command("d") == Command("redo")
    assert parse_command("y") == Command("yes")
    assert parse_command("") is None
    assert parse_command("xyz") is None


def test_pause_while_prompting_closes_the_attempt() -> None:
    op = ScriptedOperator([Cue(Command("pause"), State.PROMPTING, IDS[1]),
                           Cue(Command("resume"), State.PAUSED, None, 2.0)])
    r = Run(operator=op)
    res = r.run()
    assert r.outcomes()[:3] == [(IDS[0], "completed"), (IDS[1], "aborted"),
                                (IDS[1], "completed")]
    prompts = [e for e in r.events if e.kind == "prompt"]
    ends = [e for e in r.events if e.kind == "trial_end"]
    assert len(prompts) == len(ends) == 5
    assert res.completed == IDS


def test_terminal_operator_reads_commands_from_lines() -> None:
    import io
    import time

    from rich.console import Console

    from protocols.operator import TerminalOperator

    console = Console(file=io.StringIO(), width=100)
    op = TerminalOperator(console, io.StringIO("p\nn belt loose\ns painful\nbogus\n"))
    status = RunStatus(state=State.HOLDING, total=4, countdown_s=12.0, question="Redo? (y/n)")
    op.update(status)
    got: list[Command] = []
    deadline = time.monotonic() + 5.0
    while len(got) < 3 and time.monotonic() < deadline:
        got += op.commands()  # the reader thread delivers; poll until it has
    op.close()
    assert got == [Command("pause"), Command("note", "belt loose"), Command("skip", "painful")]
    out = console.file.getvalue()  # type: ignore[attr-defined]
    assert "HOLDING" in out
    assert "Redo? (y/n)" in out


def test_terminal_operator_on_a_real_terminal_edits_keys_without_echo() -> None:
    """On a pty: echo is off while the panel runs, keys edit the line shown in the panel,
    an unknown command is said so, and the terminal is given back as it was."""
    import io
    import os
    import termios
    import time

    from rich.console import Console

    from protocols.operator import TerminalOperator

    master, slave = os.openpty()
    tty_in = os.fdopen(slave, "r", closefd=True)
    try:
        before = termios.tcgetattr(slave)
        console = Console(file=io.StringIO(), width=100, force_terminal=True)
        op = TerminalOperator(console, tty_in)
        op.update(RunStatus(state=State.HOLDING, total=4, countdown_s=12.0))
        assert not termios.tcgetattr(slave)[3] & termios.ECHO
        os.write(master, b"s too painfX\x7ful\r")  # a typo mended with Backspace
        os.write(master, b"bogus\r")
        os.write(master, b"n belt loo")  # not yet entered
        got: list[Command] = []
        deadline = time.monotonic() + 5.0
        out = ""
        while time.monotonic() < deadline:
            got += op.commands()
            out = console.file.getvalue()  # type: ignore[attr-defined]
            if got and "> n belt loo" in out:
                break
            time.sleep(0.01)
        assert got == [Command("skip", "too painful")]
        assert "unknown command 'bogus'" in out
        assert "> n belt loo" in out
        op.close()
        assert termios.tcgetattr(slave) == before
    finally:
        tty_in.close()
        os.close(master)
