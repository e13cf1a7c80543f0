"""Verified copies of session files: ``recover`` (everything readable) and the resume check.

Neither ever touches the file it copies from. ``recover`` writes to a temporary name beside
the target, reads the new file back, checks that it holds exactly what it meant to keep
(metadata, messages per topic, samples per placement, trials) and only then moves it into
place; ``verify_copy`` checks a resumed file the same way before ``daq run --resume`` lets it
take the interrupted file's name.
"""

from __future__ import annotations

import contextlib
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from daq.session import schemas
from daq.session.contents import Damage
from daq.session.counts import Loss, Windows, losses_to_text
from daq.session.reader import Session, open_session
from daq.session.writer import CopyResult, SessionWriteError, SessionWriter


class CopyCheckError(Exception):
    """A copy does not hold what it should; the message lists what differs."""


@dataclass(frozen=True)
class RecoverResult:
    """What ``recover`` kept and what the damaged file had lost."""

    messages: int
    start_ns: int | None
    end_ns: int | None
    was_truncated: bool
    damage: str
    damages: list[Damage] = field(default_factory=list)
    losses: list[Loss] = field(default_factory=list)
    trials: int = 0  #: completed trials in the recovered file
    restored: list[str] = field(default_factory=list)  #: what was taken from a checked copy


def partial_name(target: Path) -> Path:
    """A temporary name beside ``target`` for a file being written (hidden, per process)."""
    return target.with_name(f".{target.name}.partial-{os.getpid()}")


def recover(damaged: str | os.PathLike[str], fixed: str | os.PathLike[str], *,
            force: bool = False) -> RecoverResult:
    """Copy everything readable from ``damaged`` into a new complete file ``fixed``.

    Raises SessionFileError if ``damaged`` is not a session file, FileExistsError if ``fixed``
    exists (unless ``force``), CopyCheckError if the new file does not hold what was read,
    and SessionWriteError if it cannot be written; ``fixed`` then does not exist (or is the
    old one, untouched).
    """
    src, dst = Path(damaged), Path(fixed)
    if src.resolve() == dst.resolve():
        raise ValueError("the recovered file must not overwrite the damaged one")
    if dst.exists() and not force:
        raise FileExistsError(f"{dst} exists; give --force to replace it")
    session = open_session(src)
    if not session.messages_found():
        raise CopyCheckError(f"{src} holds no readable message; nothing to recover")
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = partial_name(dst)
    restored: list[str] = []
    try:
        try:
            writer = SessionWriter(tmp)
        except SessionWriteError as exc:
            raise SessionWriteError(f"{exc}; nothing was written") from None
        try:
            with writer:
                for name, record in session.metadata.items():
                    if name != schemas.RECOVERED_RECORD:
                        writer.add_metadata(name, record)
                writer.add_metadata(schemas.RECOVERED_RECORD, _recovered_record(session))
                for name, blob in session.attachments.items():
                    writer.add_attachment(name, session.attachment_media_types.get(name, ""),
                                          blob)
                text = session.metadata.get("protocol", {}).get("text")
                if "protocol.toml" not in session.attachments and text:
                    writer.add_attachment("protocol.toml", "application/toml", text.encode())
                    restored.append("protocol.toml from the protocol record")
                result = writer.copy_all_from(session)
        except SessionWriteError as exc:
            why = str(exc).split(" while writing ")[0]
            raise SessionWriteError(f"{why} while writing the recovered copy of {src} to "
                                    f"{dst.parent}; nothing was written") from None
        problems = _compare(open_session(tmp), session, result)
        if problems:
            raise CopyCheckError(f"the recovered copy of {src} does not hold what was read "
                                 f"from it ({'; '.join(problems)}); nothing was written")
        os.replace(tmp, dst)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
    new = open_session(dst)
    return RecoverResult(
        sum(result.messages.values()), session.start_ns, session.end_ns, session.truncated,
        session.damage, list(session.damages), list(session.losses),
        sum(r.status == "completed" for r in new.trials()), restored)


def _recovered_record(session: Session) -> dict[str, str]:
    return {"from": session.path, "truncated": str(session.truncated),
            "damage": session.damage or "none", "losses": losses_to_text(session.losses)}


def _compare(new: Session, old: Session, result: CopyResult) -> list[str]:
    """What the recovered file ``new`` holds differently from what was read of ``old``."""
    problems = []
    if not new.indexed:
        problems.append(f"the new file does not check ({new.damage or 'not complete'})")
    counts = new.message_counts()
    counts.pop(schemas.METADATA_TOPIC, None)
    if counts != result.messages:
        diff = sorted(t for t in set(counts) | set(result.messages)
                      if counts.get(t) != result.messages.get(t))
        problems.append("messages differ on " + ", ".join(diff))
    for p, st in old.sensor_stats.items():
        got = new.sensor_stats.get(p)
        if got is None or (got.samples, got.lost_samples) != (st.samples, st.lost_samples):
            problems.append(f"{p}: samples differ")
    want = [(r.trial_id, r.status, r.attempt, r.hold_start_ns, r.hold_end_ns)
            for r in old.trials()]
    have = [(r.trial_id, r.status, r.attempt, r.hold_start_ns, r.hold_end_ns)
            for r in new.trials()]
    if want != have:
        problems.append("trials differ")
    meta = {k: v for k, v in new.metadata.items() if k != schemas.RECOVERED_RECORD}
    if meta != {k: v for k, v in old.metadata.items() if k != schemas.RECOVERED_RECORD}:
        problems.append("metadata differs")
    return problems


def verify_copy(path: str | os.PathLike[str], old: Session, result: CopyResult) -> list[str]:
    """What a resumed file at ``path`` lacks of the trials it copied (empty: nothing).

    Checked: the file checks whole; each copied trial is there, completed, with its times;
    per topic, the messages inside the copied windows are those copied; per placement, the
    samples of the batches inside them.
    """
    try:
        new = open_session(path)
    except Exception as exc:  # reported, never raised: the caller decides
        return [f"the resumed file cannot be read ({exc})"]
    problems = []
    if not new.indexed:
        problems.append(f"the resumed file does not check ({new.damage or 'not complete'})")
    windows = Windows(result.windows)
    kept = {r.trial_id: r for r in old.trials() if r.status == "completed"}
    have = {(r.trial_id, r.start_ns, r.end_ns, r.hold_start_ns, r.hold_end_ns)
            for r in new.trials() if r.status == "completed"}
    for tid in result.trial_ids:
        r = kept[tid]
        if (tid, r.start_ns, r.end_ns, r.hold_start_ns, r.hold_end_ns) not in have:
            problems.append(f"trial {tid} is missing")
    counts = new.message_counts(windows)
    counts.pop(schemas.METADATA_TOPIC, None)
    for topic, n in sorted(result.messages.items()):
        if counts.get(topic, 0) != n:
            problems.append(f"{topic}: {counts.get(topic, 0)} of {n} copied messages")
    want, got = _samples_in(old, windows), _samples_in(new, windows)
    for p in sorted(set(want) | set(got)):
        if got.get(p, 0) != want.get(p, 0):
            problems.append(f"{p}: {got.get(p, 0)} of {want.get(p, 0)} copied samples")
    return problems


def _samples_in(session: Session, windows: Windows) -> dict[str, int]:
    """Per placement, the samples of the batches whose first sample lies in a window."""
    out: dict[str, int] = {}
    spans = np.array(windows.spans, dtype=np.int64).reshape(-1, 2)
    topics = [t for t in session.topics() if t.startswith(schemas.SAMPLES_PREFIX)]
    for m in session.messages(topics):
        i = int(np.searchsorted(spans[:, 0], m.log_time, side="right")) - 1
        if i >= 0 and m.log_time <= spans[i, 1]:
            p = m.topic[len(schemas.SAMPLES_PREFIX):]
            out[p] = out.get(p, 0) + struct.unpack_from("<I", m.data, 12)[0]
    return out
