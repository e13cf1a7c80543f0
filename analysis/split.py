"""One session's analysis on two cores: a second process forked from the command's own.

``analyze SESSION`` forks one helper process once the file is open (the child inherits the
open session and every module already imported, so it starts at once and reads the file
itself); the helper analyses a share of the trials while this process works out the seat's
dose and the rest, then renders a share of the report's figures. Jobs and results travel
over a pipe; a job's exception is raised again here, as if the job had run here.

- Ctrl-C: the helper ignores SIGINT; this process, interrupted, stops it and waits for it
  (``close``), so no process is left behind.
- A helper that dies (out of memory, killed) is ``HelperError`` naming what it was doing.
- By default (``when_idle``) only when a core was free (not used by another process) while the
  command started: on a busy machine the work stays in one process.
- Inside a cohort worker (``analyze group``, the demo) no helper is made: those already run
  one process per core (``analysis.cohort.executor``).

Only the standard library is imported here.
"""

from __future__ import annotations

import contextlib
import importlib
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Callable
from typing import Any


class HelperError(Exception):
    """The helper process died without answering (killed, or out of memory)."""


def available() -> bool:
    """Whether a helper can be forked here (Linux: ``fork`` keeps the open session and the
    imports; elsewhere the work stays in one process)."""
    return sys.platform == "linux" and "fork" in multiprocessing.get_all_start_methods()


def call(module: str, name: str, *args: Any) -> Any:
    """``module.name(*args)``: a job given by name, so that the process sending it need not
    import the module."""
    return getattr(importlib.import_module(module), name)(*args)


def trim_heap() -> None:
    """Hand the heap's freed memory back to the system (glibc's ``malloc_trim``; elsewhere
    nothing): a process that read large tables and freed them keeps their pages otherwise,
    and a helper's memory adds to this one's."""
    if sys.platform != "linux":
        return
    import ctypes

    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        return


def _serve(conn: Any, fn: Callable[..., Any], args: tuple[Any, ...],
           preload: tuple[str, ...]) -> None:
    """The helper's loop: run the first job (inherited through the fork), then each job sent,
    sending back ``("ok", result)`` or ``("error", exception)``; ``None`` ends it. After the
    first job, ``preload``'s modules are imported, ready for the next."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    job: tuple[Callable[..., Any], tuple[Any, ...]] | None = (fn, args)
    while job is not None:
        fn, args = job
        try:
            reply: tuple[str, Any] = ("ok", fn(*args))
        except Exception as exc:  # raised again in the parent
            reply = ("error", exc)
        try:
            conn.send(reply)
        except (OSError, EOFError):  # the parent is gone
            return
        except Exception as exc:  # an exception that does not pickle: its text does
            conn.send(("error", RuntimeError(f"{type(exc).__name__}: {exc}")))
        for name in preload:
            importlib.import_module(name)
        preload = ()
        try:
            job = conn.recv()
        except (OSError, EOFError):
            return


def idle_cpu_s() -> float | None:
    """Seconds of CPU time the machine's cores have spent idle since boot, all cores together
    (``/proc/stat``), None where it cannot be read."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = f.readline().split()
        return int(fields[4]) / os.sysconf("SC_CLK_TCK")  # cpu user nice system idle ...
    except (OSError, ValueError, IndexError):
        return None


def own_cpu_s() -> float:
    """CPU seconds this process has used (every thread of it, user and system)."""
    t = os.times()
    return t.user + t.system


def free_cores(ncpu: int, idle_cores: float, own_cores: float) -> float:
    """The cores a helper could have had, on average over a stretch of time: the machine's
    ``ncpu`` less this process's own core and what other processes used, which is the time
    the cores were not idle less this process's own (``own_cores``: its threads, numpy's or
    zstd's, may keep more than one core busy while it starts; that is not another's work)."""
    others = max(0.0, ncpu - idle_cores - own_cores)
    return max(0.0, ncpu - 1 - others)


#: The share of a core that must have been free, on average, between a ``Helper``'s creation
#: and its start for it to fork (``when_idle``; ``free_cores``).
IDLE_CORE_MIN = 0.5


class Helper:
    """At most one helper process: started by :meth:`start` with its first job, given more
    with :meth:`submit`, each answered by :meth:`result` in order. A context manager: leaving
    it stops the process (at once when leaving on an exception or Ctrl-C).

    ``when_idle``: fork only if, from this object's creation to :meth:`start`, a core was
    free for the helper ``IDLE_CORE_MIN`` of the time or more (``free_cores``). On a
    machine busy with other work the second process would only share this one's time (the
    kernel gives each terminal session its share) and cost the work it repeats: one process
    is then faster."""

    def __init__(self, enabled: bool = True, preload: tuple[str, ...] = (), *,
                 when_idle: bool = False) -> None:
        self.enabled = enabled and available()
        self.preload = preload  #: modules the helper imports once its first job is done
        self.when_idle = when_idle
        self._since = (time.monotonic(), idle_cpu_s(), own_cpu_s())
        self.free_cores: float | None = None  #: the free cores measured at start (when_idle)
        self._proc: Any = None
        self._conn: Any = None
        self._doing: list[str] = []

    @property
    def running(self) -> bool:
        """Whether a helper process was started (and not closed)."""
        return self._proc is not None

    @property
    def pid(self) -> int | None:
        """The helper process's id (None when none runs)."""
        return None if self._proc is None else int(self._proc.pid)

    def start(self, what: str, fn: Callable[..., Any], *args: Any) -> bool:
        """Fork the helper with its first job, ``fn(*args)`` (``args`` are inherited, not
        pickled); False (nothing started) when helpers are off, no core was free
        (``when_idle``) or one already runs."""
        if not self.enabled or self._proc is not None:
            return False
        if self.when_idle:
            t0, idle0, own0 = self._since
            idle, dt = idle_cpu_s(), time.monotonic() - t0
            if idle is None or idle0 is None or dt <= 0:
                return False
            self.free_cores = free_cores(os.cpu_count() or 1, (idle - idle0) / dt,
                                         (own_cpu_s() - own0) / dt)
            if self.free_cores < IDLE_CORE_MIN:
                return False
        ctx = multiprocessing.get_context("fork")
        mine, theirs = ctx.Pipe()
        proc = ctx.Process(target=_serve, args=(theirs, fn, args, self.preload), daemon=True,
                           name="analyze-helper")
        proc.start()
        theirs.close()
        self._proc, self._conn = proc, mine
        self._doing.append(what)
        return True

    def submit(self, what: str, fn: Callable[..., Any], *args: Any) -> None:
        """Send the running helper one more job (``fn`` and ``args`` are pickled)."""
        if self._proc is None:
            raise RuntimeError("no helper process is running")
        try:
            self._conn.send((fn, args))
        except (OSError, EOFError):
            raise self._died(what) from None
        self._doing.append(what)

    def pending(self, what: str) -> bool:
        """Whether a job ``what`` was sent and not yet answered."""
        return what in self._doing

    def result(self) -> Any:
        """The answer to the oldest job not yet answered (its exception raised here)."""
        what = self._doing.pop(0)
        try:
            status, value = self._conn.recv()
        except (OSError, EOFError):
            raise self._died(what) from None
        if status == "error":
            raise value
        return value

    def _died(self, what: str) -> HelperError:
        code = None
        if self._proc is not None:
            self._proc.join(timeout=1.0)  # its end seen: how it ended
            code = self._proc.exitcode
        self.close(now=True)
        how = (f"was killed by signal {-code}" if code is not None and code < 0
               else "ended" if code is not None else "stopped answering")
        return HelperError(f"the helper process {how} while {what} (out of memory? try "
                          "--jobs 1)")

    def close(self, now: bool = False) -> None:
        """Stop the helper: ask it to end (or, ``now``, terminate it) and wait for it."""
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        self._doing.clear()
        if proc is None:
            return
        if not now:
            with contextlib.suppress(OSError, EOFError):
                conn.send(None)
            proc.join(timeout=5.0)
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout=5.0)
        if proc.is_alive():
            os.kill(proc.pid, signal.SIGKILL)
            proc.join()
        conn.close()

    def __enter__(self) -> Helper:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.close(now=exc_type is not None)
