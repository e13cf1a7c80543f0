"""Rewrite a damaged (cut short) session file as a complete one."""

from __future__ import annotations

import os
from dataclasses import dataclass

from daq.session.reader import open_session
from daq.session.writer import SessionWriter


@dataclass(frozen=True)
class RecoverResult:
    """What ``recover`` kept: message count and the session time span (ns)."""

    messages: int
    start_ns: int | None
    end_ns: int | None
    was_truncated: bool
    damage: str


def recover(damaged: str | os.PathLike[str], fixed: str | os.PathLike[str]) -> RecoverResult:
    """Copy everything readable from ``damaged`` into a new complete file ``fixed``.

    Raises SessionFileError if ``damaged`` is not a session file at all and SessionWriteError
    if ``fixed`` cannot be written.
    """
    if os.path.abspath(damaged) == os.path.abspath(fixed):
        raise ValueError("the recovered file must not overwrite the damaged one")
    session = open_session(damaged)
    writer = SessionWriter(fixed)
    try:
        for name, record in session.metadata.items():
            writer.add_metadata(name, record)
        for name, blob in session.attachments.items():
            writer.add_attachment(name, session.attachment_media_types.get(name, ''), blob)
        count = 0
        for topic, log_time, publish_time, data in session.iter_encoded():
            writer.add_encoded(topic, log_time, publish_time, bytes(data))
            count += 1
    finally:
        writer.close()
    return RecoverResult(count, session.start_ns, session.end_ns, session.truncated,
                         session.damage)

