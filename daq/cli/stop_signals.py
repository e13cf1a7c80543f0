"""Stop signals as data: Ctrl-C (SIGINT), a plain kill (SIGTERM) and a closed terminal (SIGHUP)
set a flag that the run loop reads at each tick, and turns into its clean abort path.

A handler that raises (Python's default for SIGINT, ``KeyboardInterrupt``) lands wherever the
main thread happens to be: inside a ``__del__``, a callback or a lock, where it can be lost
or deadlock, so an operator's Ctrl-C was sometimes ignored. Here the handler only records
which signal came. A second Ctrl-C while the first is still waiting to be taken forces the
way out (``KeyboardInterrupt``): the recording's ``finally`` blocks still close the file.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType, TracebackType
from typing import Any

#: what the operator is told ("interrupted by Ctrl-C"), per signal
SIGNAL_NAMES = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM", signal.SIGHUP: "SIGHUP"}


class StopSignals:
    """While entered (from the main thread), a stop signal sets ``reason`` instead of raising.

    ``requested()`` is what the run loop asks each tick: the first signal's name, or None.
    Off the main thread (where no handler can be set) it installs nothing and stays None.
    """

    def __init__(self) -> None:
        self.reason: str | None = None
        self._old: dict[signal.Signals, Any] = {}  # the handlers to put back

    def requested(self) -> str | None:
        """The name of the first stop signal received (``Ctrl-C``, ``SIGTERM``, ``SIGHUP``)."""
        return self.reason

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        sig = signal.Signals(signum)
        if self.reason is not None and sig == signal.SIGINT:
            raise KeyboardInterrupt(SIGNAL_NAMES[sig])  # the second Ctrl-C: force out
        if self.reason is None:
            self.reason = SIGNAL_NAMES[sig]

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handle) for s in SIGNAL_NAMES}
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}
