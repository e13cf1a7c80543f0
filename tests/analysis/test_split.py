"""One session on two processes (analysis.split): the same numbers and files as on one, a
helper's error raised as if it ran here, a helper that dies one clear error, and no process
left behind by Ctrl-C."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.report.session import write_session_report
from analysis.split import Helper, HelperError, available
from analysis.trials import AnalysisError, SessionAnalysis, analyze_session
from tests.analysis.synth import write_session
from tests.processes import children

pytestmark = pytest.mark.skipif(not available(), reason="the helper process needs fork")

ROOT = Path(__file__).parents[2]
SAMPLE = ROOT / "sample_data" / "demo_nominal_200hz.mcap"


def _transfer(post: str, f: float) -> complex:
    return complex((1.6 if post == "a0" else 1.2) * np.exp(-0.3j) * (1 + 0.05 * f))


def _same_analysis(one: SessionAnalysis, two: SessionAnalysis) -> None:
    pd.testing.assert_frame_equal(one.trials_frame(), two.trials_frame(), check_exact=True)
    assert one.exposure is not None
    assert two.exposure is not None
    assert json.dumps(one.exposure.as_dict()) == json.dumps(two.exposure.as_dict())
    assert np.array_equal(one.exposure.curve_vdv, two.exposure.curve_vdv)
    assert (one.warnings, one.truncated) == (two.warnings, two.truncated)


def _same_report(an: SessionAnalysis, tmp: Path) -> None:
    """The report written on one process and on two: every file the same, byte for byte (the
    PDFs but for their creation date)."""
    write_session_report(an, tmp / "one")
    with Helper() as helper:
        # the helper forked for a first job, as analyze_session does, then given the figures
        assert helper.start("waiting", time.sleep, 0)
        assert helper.result() is None
        write_session_report(an, tmp / "two", helper=helper)
    names = sorted(p.name for p in (tmp / "one").iterdir())
    assert names == sorted(p.name for p in (tmp / "two").iterdir())
    for name in names:
        a, b = ((tmp / d / name).read_bytes() for d in ("one", "two"))
        if name.endswith(".pdf"):
            a, b = (b"".join(x for x in v.splitlines() if b"/CreationDate" not in x)
                    for v in (a, b))
        assert a == b, name


def test_two_processes_give_the_numbers_of_one(tmp_path: Path) -> None:
    path = write_session(tmp_path / "s.mcap", _transfer, freqs=(2.0, 4.0), hold_s=4.0)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])  # a cut file: analysed up to the cut
    for p in (path, cut):
        with Helper() as helper:
            two = analyze_session(str(p), helper=helper)
            assert helper.running  # the trials were shared
        _same_analysis(analyze_session(str(p)), two)
    assert two.truncated


@pytest.mark.slow
def test_two_processes_on_a_recorded_session(tmp_path: Path) -> None:
    """The committed sample (samples between the trials too: the helper reads the seat's
    windows, this process its whole record): its numbers, and the report's files."""
    with Helper() as helper:
        two = analyze_session(str(SAMPLE), helper=helper)
    _same_analysis(analyze_session(str(SAMPLE)), two)
    _same_report(two, tmp_path)


def _refuse(path: str) -> None:
    raise AnalysisError(f"{path}: refused")


def test_a_helpers_error_is_raised_as_if_it_ran_here() -> None:
    with Helper() as helper:
        assert helper.start("refusing", _refuse, "x.mcap")
        with pytest.raises(AnalysisError, match=r"^x.mcap: refused$"):
            helper.result()
        helper.submit("sleeping", time.sleep, 0)  # and it serves the next job
        assert helper.result() is None


def _die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def test_a_helper_that_dies_is_one_clear_error() -> None:
    with Helper() as helper:
        assert helper.start("analysing the trials of x.mcap", _die)
        with pytest.raises(HelperError, match=r"was killed by signal 9 while analysing the trials "
                                              r"of x\.mcap"):
            helper.result()
        assert not helper.running


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[-1].startswith("Z")  # a zombie is gone but for its exit
    except FileNotFoundError:
        return True


def test_leaving_on_ctrl_c_stops_the_helper_at_once() -> None:
    t = time.monotonic()
    pid = None
    with contextlib.suppress(KeyboardInterrupt), Helper() as helper:
        assert helper.start("sleeping", time.sleep, 60)
        pid = helper.pid
        assert pid is not None
        os.kill(pid, signal.SIGINT)  # Ctrl-C reaches the whole group: the helper ignores it
        time.sleep(0.2)
        assert not _gone(pid)
        raise KeyboardInterrupt
    assert pid is not None
    assert _gone(pid)
    assert time.monotonic() - t < 5  # terminated, not waited for


def test_ctrl_c_during_analyze_leaves_no_process(tmp_path: Path) -> None:
    """Ctrl-C (SIGINT to the terminal's process group) once the helper runs: exit 130 without
    a traceback, and neither process left."""
    proc = subprocess.Popen([sys.executable, "-m", "analysis", str(SAMPLE), "--jobs", "2",
                             "--out", str(tmp_path / "out")], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 60
    helpers: list[int] = []
    while not helpers and proc.poll() is None and time.monotonic() < deadline:
        helpers = children(proc.pid)
        time.sleep(0.01)
    assert helpers, "the helper process never started"
    os.killpg(proc.pid, signal.SIGINT)
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert all(_gone(pid) for pid in helpers)
    assert not (tmp_path / "out").exists()  # nothing half-written


@pytest.mark.parametrize(("need", "forks"), [(0.0, True), (1e9, False)])
def test_when_idle_forks_only_with_a_core_free(monkeypatch: pytest.MonkeyPatch, need: float,
                                               forks: bool) -> None:
    """The idle share of the cores is measured from the helper's creation to its start; no
    helper below ``IDLE_CORE_MIN`` (the work then stays in this process)."""
    import analysis.split

    monkeypatch.setattr(analysis.split, "IDLE_CORE_MIN", need)
    with Helper(when_idle=True) as helper:
        time.sleep(0.05)
        assert helper.start("sleeping", time.sleep, 0) is forks
        assert helper.free_cores is not None
        assert helper.free_cores >= 0
        assert helper.running is forks


def test_a_core_is_free_when_only_this_process_kept_the_other_busy() -> None:
    """While ``analyze`` starts, its own threads (numpy's, zstd's) may keep 1.3-1.5 of two
    cores busy (measured); only other processes' use counts against a helper."""
    from analysis.split import free_cores

    assert free_cores(2, idle_cores=0.55, own_cores=1.45) == pytest.approx(1.0)
    assert free_cores(2, idle_cores=1.0, own_cores=1.0) == pytest.approx(1.0)
    assert free_cores(2, idle_cores=0.0, own_cores=1.0) == pytest.approx(0.0)  # one other
    assert free_cores(2, idle_cores=0.3, own_cores=1.0) == pytest.approx(0.3)
    assert free_cores(4, idle_cores=0.0, own_cores=1.0) == pytest.approx(0.0)
    assert free_cores(4, idle_cores=1.0, own_cores=1.0) == pytest.approx(1.0)  # two others


def test_analyze_whose_helper_dies_says_so_in_one_line(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    from typer.testing import CliRunner

    import analysis.trials
    from analysis.cli import app

    path = write_session(tmp_path / "s.mcap", _transfer, freqs=(2.0, 4.0), hold_s=4.0)
    monkeypatch.setattr(analysis.trials, "trial_results", lambda *_: _die())
    res = CliRunner().invoke(app, ["session", str(path), "--jobs", "2", "--out",
                                   str(tmp_path / "out")])
    assert res.exit_code == 1, res.output
    assert "Traceback" not in res.output
    assert f"error: the helper process was killed by signal 9 while analysing the trials of " \
           f"{path} (out of memory? try --jobs 1)" in " ".join(res.output.split())
    assert not (tmp_path / "out").exists()
