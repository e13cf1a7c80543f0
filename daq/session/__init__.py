"""The session file: one crash-safe MCAP file per session (layout: docs/session-format.md)."""

from __future__ import annotations

from daq.session.reader import (
    SampleTable,
    SensorStats,
    Session,
    SessionFileError,
    TrialRecord,
    build_trials,
    open_session,
)
from daq.session.writer import SessionWriteError, SessionWriter

__all__ = [
    "SampleTable",
    "SensorStats",
    "Session",
    "SessionFileError",
    "SessionWriteError",
    "SessionWriter",
    "TrialRecord",
    "build_trials",
    "open_session",
]
