"""Operator interfaces: the terminal one (rich), the automatic one (``--yes``) and a scripted
one for tests. Each is fed the runner's status every tick and hands back commands; none blocks
the runner, so commands act at the next tick (about 50 ms).

The panel is drawn by rich's refresh thread (4 times a second) from the last status, so it
can say when that status is old: a run that has not updated it for ``STALE_S`` (a stalled
poll, a blocked subscriber) is named in red at the top. A live dashboard's freshness (how far
behind its viewer link is, and the clock time its trial card should read) has its own line.

Terminal commands, one per line (Enter). On a terminal the keys are read one by one with
echo off and the line being typed is shown inside the panel, so typing never tears the
redrawn panel; piped input is read line by line.

    y / n          answer the question shown (start the trial, redo, override ...)
    p [reason]     pause          r            resume
    s <reason>     skip trial     d            redo trial
    n <text>       note           a <reason>   abort session
"""

from __future__ import annotations

import codecs
import contextlib
import os
import queue
import sys
import termios
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import IO, Any

from rich.console import Console, Group
from rich.live import Live
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from protocols.interfaces import Command, RunStatus
from protocols.states import State

_KEYS = {"p": "pause", "r": "resume", "s": "skip", "d": "redo", "n": "note", "a": "abort",
         "y": "yes", "yes": "yes", "no": "no"}
_WORDS = {"pause", "resume", "skip", "redo", "note", "abort"}
#: the panel says its status is old once the run has not updated it for this long, s
STALE_S = 3.0
#: a line about the live dashboard and whether it is a warning, or None (no dashboard)
LiveLine = Callable[[], "tuple[str, bool] | None"]


def parse_command(line: str) -> Command | None:
    """``"s too painful"`` -> ``Command("skip", "too painful")``; None for a blank or unknown line.

    A bare ``n`` is "no"; ``n`` followed by text is a note.
    """
    line = line.strip()
    if not line:
        return None
    word, _, rest = line.partition(" ")
    w = word.lower()
    if w == "n":
        return Command("note", rest.strip()) if rest.strip() else Command("no")
    kind = _KEYS.get(w) or (w if w in _WORDS else None)
    return Command(kind, rest.strip()) if kind else None


class AutoOperator:
    """``--yes``: answers every question with its automatic answer; no key reading.

    ``on_update`` (optional) sees every status, for progress output.
    """

    def __init__(self, on_update: Callable[[RunStatus], None] | None = None) -> None:
        self._pending: list[Command] = []
        self._asked = ""
        self._on_update = on_update

    def update(self, status: RunStatus) -> None:
        """Queue the answer to a new question."""
        if status.question and status.question != self._asked:
            self._pending.append(Command("yes" if status.auto_answer else "no"))
        self._asked = status.question
        if self._on_update is not None:
            self._on_update(status)

    def close(self) -> None:
        """Nothing to give back."""

    def commands(self) -> list[Command]:
        """The queued answers."""
        out, self._pending = self._pending, []
        return out


@dataclass
class Cue:
    """A scripted command given once, when the runner is in ``state`` (for ``trial_id``, if
    given) and has been for ``after_s`` seconds of session time."""

    command: Command
    state: State
    trial_id: str | None = None
    after_s: float = 0.0
    fired_at_ns: int | None = None


class ScriptedOperator(AutoOperator):
    """A test operator: gives ``cues`` at their moments and answers questions like ``--yes``
    (or from ``answers``, consumed in order, when given)."""

    def __init__(self, cues: Sequence[Cue], answers: Sequence[bool] = ()) -> None:
        super().__init__()
        self.cues = list(cues)
        self.answers = list(answers)
        self.questions: list[str] = []
        self._since: tuple[State, str | None, int] | None = None

    def update(self, status: RunStatus) -> None:
        """Fire due cues; answer new questions."""
        tid = status.trial.trial_id if status.trial else None
        if self._since is None or self._since[:2] != (status.state, tid):
            self._since = (status.state, tid, status.t_ns)
        for cue in self.cues:
            if cue.fired_at_ns is None and cue.state == status.state and \
                    cue.trial_id in (None, tid) and \
                    status.t_ns - self._since[2] >= cue.after_s * 1e9:
                cue.fired_at_ns = status.t_ns
                self._pending.append(cue.command)
        if status.question and status.question != self._asked:
            self.questions.append(status.question)
            yes = self.answers.pop(0) if self.answers else status.auto_answer
            self._pending.append(Command("yes" if yes else "no"))
        self._asked = status.question


class TerminalOperator:
    """The operator's view in the terminal (rich), with commands read from ``stdin`` on a
    background thread so that they act while a hold or rest counts down."""

    def __init__(self, console: Console | None = None, stdin: IO[str] | None = None, *,
                 live: LiveLine | None = None,
                 now: Callable[[], float] = time.monotonic) -> None:
        self.console = console or Console()
        self._stdin = stdin or sys.stdin
        self._q: queue.Queue[Command] = queue.Queue()
        self._live_line = live
        self._now = now
        self._updated_at = now()
        self._started = False
        self._thread = threading.Thread(target=self._read, daemon=True, name="operator-stdin")
        self._lock = threading.Lock()
        self._status: RunStatus | None = None
        self._typed = ""  # the line being typed (terminal mode)
        self._said = ""  # what became of the last line entered
        self._tty_saved: list[Any] | None = None
        self._live = Live(console=self.console, refresh_per_second=4, transient=False,
                          get_renderable=self._panel)

    def _read(self) -> None:
        if self._tty_saved is not None:
            self._read_keys()
            return
        for line in self._stdin:
            self._enter(line)

    def _read_keys(self) -> None:
        """Key by key (echo off): Enter submits, Backspace and Ctrl-U edit."""
        fd = self._stdin.fileno()
        utf8 = codecs.getincrementaldecoder("utf-8")(errors="ignore")
        while True:
            try:
                data = os.read(fd, 64)
            except OSError:
                return
            if not data:
                return
            for ch in utf8.decode(data):
                if ch in "\r\n":
                    line, self._typed = self._typed, ""
                    self._enter(line)
                elif ch in "\x7f\x08":
                    self._typed = self._typed[:-1]
                elif ch == "\x15":
                    self._typed = ""
                elif ch.isprintable():
                    self._typed += ch
            self._redraw()

    def _enter(self, line: str) -> None:
        cmd = parse_command(line)
        if cmd is not None:
            self._q.put(cmd)
            self._said = ""
        elif line.strip():
            self._said = f"unknown command {line.strip()!r}"
        self._redraw()

    def _panel(self) -> Panel | Text:
        """What rich draws at each refresh: the last status, and how old it is."""
        st = self._status
        if st is None:
            return Text("")
        live = None
        if self._live_line is not None:
            with contextlib.suppress(Exception):  # the dashboard must never break the panel
                live = self._live_line()
        return render(st, typed=self._typed, said=self._said, live=live,
                      age_s=self._now() - self._updated_at)

    def _redraw(self) -> None:
        with self._lock:
            if self._started and self._status is not None:
                self._live.refresh()

    def update(self, status: RunStatus) -> None:
        """Take the run's status (a copy: the panel is drawn from another thread)."""
        self._status = replace(status, health=dict(status.health),
                               messages=list(status.messages))
        self._updated_at = self._now()
        if not self._started:
            self._started = True
            self._quiet_terminal()
            self._thread.start()
            self._live.start()
        self._redraw()

    def _quiet_terminal(self) -> None:
        """On a terminal, turn off echo and line buffering (signals such as Ctrl-C stay on)."""
        try:
            fd = self._stdin.fileno()
            if not os.isatty(fd):
                return
            saved = termios.tcgetattr(fd)
        except (OSError, ValueError, termios.error):
            return  # not a file descriptor (a StringIO in tests) or not a terminal
        quiet = list(saved)
        quiet[3] = int(saved[3]) & ~(termios.ECHO | termios.ICANON)
        quiet[6] = list(saved[6])
        quiet[6][termios.VMIN], quiet[6][termios.VTIME] = 1, 0
        termios.tcsetattr(fd, termios.TCSADRAIN, quiet)
        self._tty_saved = saved

    def commands(self) -> list[Command]:
        """Commands typed since the last call."""
        out: list[Command] = []
        while True:
            try:
                out.append(self._q.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        """Stop drawing and give the terminal back as it was (the reader thread is a daemon
        and ends with the program)."""
        if self._started:
            with self._lock:
                self._live.stop()
        if self._tty_saved is not None:
            with contextlib.suppress(OSError, termios.error):
                termios.tcsetattr(self._stdin.fileno(), termios.TCSADRAIN, self._tty_saved)
            self._tty_saved = None


def render(st: RunStatus, typed: str | None = None, said: str = "",
           live: tuple[str, bool] | None = None, age_s: float = 0.0) -> Panel:
    """The operator panel for ``st``; ``typed`` is the command line being typed (shown when
    not None), ``said`` what became of the last one, ``live`` the live dashboard's line and
    whether it warns, ``age_s`` how long ago the run last updated ``st``, s."""
    t = st.trial
    head = Text(f"{st.state.value.upper()}", style="bold cyan")
    if t is not None:
        head.append(f"  trial {t.trial_id} (posture {t.posture}, {t.frequency_hz:g} Hz, "
                    f"repeat {t.repeat}, attempt {st.attempt})", style="bold")
    head.append(f"   {st.done}/{st.total} done")
    lines: list[Text | Table] = [head]
    if age_s >= STALE_S:
        lines.append(Text(f"NO UPDATE FROM THE RUN FOR {age_s:.0f} s: what this panel shows "
                          "is old", style="bold white on red"))
    if st.countdown_s > 0:
        lines.append(Text(f"{st.state.value}: {st.countdown_s:5.0f} s left", style="yellow"))
    if st.question:
        lines.append(Text(f"? {st.question}", style="bold magenta"))
    if st.exposure is not None:
        e = st.exposure
        style = {"ok": "green", "warning": "yellow", "limit": "bold red"}[e.action]
        lines.append(Text(f"exposure VDV {e.vdv_total_m_s175:.2f} m/s^1.75 (action "
                          f"{e.action_m_s175:g}, limit {e.limit_m_s175:g}); this hold "
                          f"{e.vdv_trial_m_s175:.2f}", style=style))
    if st.health:
        tab = Table("sensor", "rate Hz", "drops", "checksum", "state", box=None)
        for p, h in st.health.items():
            ok = h.connected and not h.message
            tab.add_row(p, f"{h.delivered_hz:.0f}/{h.configured_hz:.0f}", str(h.suspected_drops),
                        str(h.checksum_errors),
                        Text("ok" if ok else (h.message or "disconnected"),
                             style="green" if ok else "red"))
        lines.append(tab)
    for m in st.messages:
        lines.append(Text(m, style="dim"))
    if live is not None:
        lines.append(Text(live[0], style="bold red" if live[1] else "dim"))
    if said:
        lines.append(Text(said, style="red"))
    lines.append(Text("y/n answer · p pause · r resume · s <reason> skip · d redo · "
                      "n <text> note · a <reason> abort", style="dim"))
    if typed is not None:
        lines.append(Text(f"> {typed}▏", style="bold"))
    return Panel(Group(*lines), title="daq run")
