"""A closed terminal or a plain kill ends a run as Ctrl-C does: a complete session file."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from daq.session import open_session

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_signal_mid_run_leaves_a_complete_file(tmp_path: Path, sig: signal.Signals) -> None:
    out = tmp_path / "s.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "daq", "run", "demo", "--rig", "sim", "--subject", "S01",
         "--fast", "--yes", "--out", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    for line in proc.stdout:  # one line per finished trial
        if "completed" in line:
            break
    proc.send_signal(sig)
    out_text, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    said = "Ctrl-C" if sig == signal.SIGINT else sig.name
    assert f"aborted: interrupted by {said};" in out_text, out_text
    # the operator is told how to finish the session
    assert f"to run the rest: daq run demo --rig sim --subject S01 --resume {out} --fast" \
        in out_text, out_text
    session = open_session(out)
    assert not session.truncated
    kinds = [e.kind for e in session.events]
    assert kinds[-1] == "session_end"
    statuses = [t.status for t in session.trials()]
    assert statuses[0] == "completed"
    assert "aborted" in statuses or len(statuses) < 36
