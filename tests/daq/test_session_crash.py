"""Crash safety: a killed writer, a write error after N bytes, a really full (tmpfs) disk."""

from __future__ import annotations

import errno
import os
import random
import signal
import subprocess
import sys
import textwrap
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from daq.session import SessionWriteError, SessionWriter, open_session
from tests.daq.test_session import BATCH, DT_NS, RATE_HZ, make_stream

REPO = Path(__file__).resolve().parents[2]


class FillingFile:
    """A real file that refuses bytes with ENOSPC once ``limit`` bytes were written."""

    def __init__(self, path: Path, limit: int) -> None:
        self._f = open(path, "wb")  # noqa: SIM115
        self.limit = limit
        self.name = str(path)

    def write(self, data: Any) -> int:
        room = self.limit - self._f.tell()
        if len(data) > room:
            self._f.write(bytes(data)[: max(room, 0)])
            self._f.flush()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._f.write(data)

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        self._f.flush()

    def fileno(self) -> int:
        return self._f.fileno()

    def close(self) -> None:
        self._f.close()


def _fill(writer: SessionWriter, seconds: float) -> tuple[SessionWriteError | None, float]:
    """Feed the writer until it fails; return the error and the session time sent, s."""
    sent = 0.0
    for item in make_stream(seconds):
        try:
            writer(item)
        except SessionWriteError as exc:
            return exc, sent
        t = getattr(item, "t_ns", None)
        if isinstance(t, np.ndarray):
            sent = (int(t[-1]) + DT_NS) / 1e9
    return None, sent


def test_injected_enospc_stops_cleanly_with_a_readable_file(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    f = FillingFile(path, limit=200_000)
    writer = SessionWriter(f)  # type: ignore[arg-type]
    writer.add_metadata("subject", {"id": "P01"})
    err, sent_s = _fill(writer, 30.0)
    assert err is not None
    msg = str(err)
    assert msg.startswith("disk full while writing")
    assert "readable up to" in msg
    assert "\n" not in msg
    with pytest.raises(SessionWriteError):  # it stays failed, and says so again
        writer(make_stream(0.1)[0])
    writer.close()  # must not raise a second time
    f.close()
    s = open_session(path)
    assert s.truncated
    assert s.metadata["subject"] == {"id": "P01"}
    got_s = len(s.samples("seat")) / RATE_HZ
    assert sent_s - 1.1 <= got_s <= sent_s
    safe_s = float(msg.split("session time ")[1].split(" s")[0])
    assert got_s >= safe_s - BATCH / RATE_HZ


def test_a_file_that_cannot_be_created_says_so(tmp_path: Path) -> None:
    with pytest.raises(SessionWriteError) as err:
        SessionWriter(tmp_path / "no-such-dir" / "s.mcap")
    assert "cannot create" in str(err.value)
    assert "readable" not in str(err.value)  # nothing was recorded, so nothing to promise


def test_tiny_tmpfs_fills_up_cleanly(tmp_path: Path) -> None:
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)],
                             capture_output=True)
    if mounted.returncode != 0:
        pytest.skip("mounting a tmpfs is not permitted here")
    try:
        path = mnt / "s.mcap"
        writer = SessionWriter(path)
        err, sent_s = _fill(writer, 60.0)
        writer.close()
        assert err is not None
        assert str(err).startswith("disk full while writing")
        s = open_session(path)
        got_s = len(s.samples("plate")) / RATE_HZ
        assert s.truncated
        assert got_s > 0.5
        assert sent_s - 1.1 <= got_s
    finally:
        subprocess.run(["umount", str(mnt)], check=True)


CHILD = textwrap.dedent("""
    import sys
    from daq.session import SessionWriter
    from daq.stream import SampleBatch
    from tests.daq.test_session import make_stream
    w = SessionWriter(sys.argv[1])
    for item in make_stream(30.0):
        w(item)
        if isinstance(item, SampleBatch) and item.placement == "plate":
            # report the time handed over, then wait for the parent's go-ahead
            print(int(item.t_ns[-1]), flush=True)
            if sys.stdin.readline() != "go\\n":
                break
""")


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_kill_9_mid_stream_loses_at_most_a_second(tmp_path: Path, seed: int) -> None:
    path = tmp_path / f"killed-{uuid.uuid4().hex[:6]}.mcap"
    kill_at_ns = int(random.Random(seed).uniform(1.5, 6.0) * 1e9)
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], cwd=REPO,
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert child.stdin is not None
    assert child.stdout is not None
    try:
        while True:
            line = child.stdout.readline()
            assert line, "writer child ended early"
            handed_ns = int(line)
            if handed_ns >= kill_at_ns:
                break
            child.stdin.write("go\n")
            child.stdin.flush()
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.wait(timeout=30)
    s = open_session(path)
    assert s.truncated
    t = s.samples("plate").t_ns
    lost_s = (handed_ns - (int(t[-1]) if len(t) else 0)) / 1e9
    assert 0 <= lost_s <= 1.05
    assert len(t) > 0
