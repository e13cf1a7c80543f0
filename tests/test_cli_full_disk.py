"""A disk that fills up during each writing command (issue 14 section 4).

The disk is a real tmpfs of a few hundred kB when the test may mount one (as root); else
ENOSPC is injected where every output of these commands is opened, ``open()`` (a shared byte
budget for the files under the folder), so the commands meet the error on their own write
path. Either way: one line naming the full disk, exit 1, no traceback; a session being
recorded stays readable and the way to go on is printed; any other output is either complete
or absent, never half-written.
"""

from __future__ import annotations

import builtins
import contextlib
import errno
import io
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from analysis.cli import app as analyze_app
from daq.cli import app as daq_app
from daq.cli_errors import main
from daq.session import open_session
from tests.daq.damage import study_items, write_study
from tests.protocols.test_run_sim import SHORT

REPO = Path(__file__).resolve().parents[1]
CAPTURE = REPO / "sample_data" / "capture_seat.wit"


class _Budget:
    """Files opened for writing under ``root`` share ``size`` bytes, then get ENOSPC."""

    def __init__(self, root: Path, size: int) -> None:
        self.root, self.left = str(root), size

    def wrap(self, f: Any) -> Any:
        budget = self

        class Limited:
            def write(self, data: Any) -> int:
                n = len(data)
                if n > budget.left:
                    f.write(data[: budget.left])
                    f.flush()
                    budget.left = 0
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), f.name)
                budget.left -= n
                return int(f.write(data))

            def __getattr__(self, name: str) -> Any:
                return getattr(f, name)

            def __enter__(self) -> Any:
                return self

            def __exit__(self, *exc: object) -> None:
                f.close()

            def __iter__(self) -> Any:
                return iter(f)

        return Limited()


@contextlib.contextmanager
def small_disk(tmp_path: Path, size_kb: int,
               monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A folder on a file system of ``size_kb`` kB (see the module docstring)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs",
                              str(mnt)], capture_output=True, check=False).returncode == 0
    if mounted:
        try:
            yield mnt
        finally:
            subprocess.run(["umount", "-l", str(mnt)], check=False)
        return
    budget = _Budget(mnt, size_kb * 1024)
    real_open = builtins.open

    def limited_open(file: Any, mode: str = "r", *args: Any, **kw: Any) -> Any:
        f = real_open(file, mode, *args, **kw)
        if any(c in mode for c in "wax+") and str(os.fspath(file)).startswith(budget.root):
            return budget.wrap(f)
        return f

    monkeypatch.setattr(builtins, "open", limited_open)
    monkeypatch.setattr(io, "open", limited_open)  # pathlib's way in
    yield mnt


def _run(prog: str, args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    with pytest.raises(SystemExit) as done:
        main(daq_app if prog == "daq" else analyze_app, args=args, prog_name=prog)
    code = done.value.code
    return (int(code) if isinstance(code, int) else 1), capsys.readouterr().err


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*") if ".partial-" in p.name)


def _check_failed(code: int, err: str, lines: int = 1) -> None:
    assert code == 1, err
    assert "Traceback" not in err
    assert "disk full" in err, err
    assert len(err.strip().splitlines()) <= lines, err


def test_daq_record_fills_the_disk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    with small_disk(tmp_path, 256, monkeypatch) as disk:
        out = disk / "r.mcap"
        code, err = _run("daq", ["record", "sim", "--fast", "--duration", "60", "--out",
                                 str(out)], capsys)
        _check_failed(code, err)
        assert "readable up to" in err
        s = open_session(out)
        assert s.truncated
        assert len(s.samples("seat")) > 400


def test_daq_run_fills_the_disk_and_says_how_to_go_on(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    proto = tmp_path / "short.toml"
    proto.write_text(SHORT)
    with small_disk(tmp_path, 300, monkeypatch) as disk:
        out = disk / "s.mcap"
        code, err = _run("daq", ["run", str(proto), "--rig", "sim", "--subject", "S01",
                                 "--fast", "--out", str(out)], capsys)
        _check_failed(code, err, lines=3)
        assert f"--resume {out}" in err
        s = open_session(out)
        assert s.truncated
        assert s.metadata["subject"]["id"] == "S01"


def test_daq_recover_fills_the_disk_and_writes_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    src = write_study(tmp_path / "s.mcap")
    with small_disk(tmp_path, 200, monkeypatch) as disk:
        code, err = _run("daq", ["recover", str(src), "--out", str(disk / "r.mcap")], capsys)
        _check_failed(code, err)
        assert "nothing was written" in err
        assert not (disk / "r.mcap").exists()
        assert _leftovers(disk) == []


def test_daq_decode_fills_the_disk_and_writes_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    with small_disk(tmp_path, 64, monkeypatch) as disk:
        code, err = _run("daq", ["decode", str(CAPTURE), "--out", str(disk / "x.csv")],
                         capsys)
        _check_failed(code, err)
        assert not (disk / "x.csv").exists()
        assert _leftovers(disk) == []


def _analysable(path: Path, subject: str = "S01") -> Path:
    """A small session that analyses (4 trials with 4.7 s steady windows)."""
    return write_study(path, study_items(trials=4, trial_s=8.0), subject=subject)


def test_analyze_fills_the_disk_and_keeps_the_old_report(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    session = _analysable(tmp_path / "s.mcap")
    with small_disk(tmp_path, 160, monkeypatch) as disk:
        report = disk / "report"
        report.mkdir()
        (report / "report.html").write_text("the previous report")
        code, err = _run("analyze", ["session", str(session), "--out", str(report)], capsys)
        _check_failed(code, err)
        assert "nothing was written" in err
        assert sorted(p.name for p in report.iterdir()) == ["report.html"]
        assert (report / "report.html").read_text() == "the previous report"
        assert _leftovers(disk) == []


def test_analyze_model_fills_the_disk_and_writes_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    with small_disk(tmp_path, 48, monkeypatch) as disk:
        code, err = _run("analyze", ["model", "curves", "--out", str(disk / "m")], capsys)
        _check_failed(code, err)
        assert not (disk / "m").exists()
        assert _leftovers(disk) == []


def test_analyze_group_fills_the_disk_and_writes_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    one = _analysable(tmp_path / "one.mcap", "S01")
    two = _analysable(tmp_path / "two.mcap", "S02")
    with small_disk(tmp_path, 120, monkeypatch) as disk:
        code, err = _run("analyze", ["group", str(one), str(two), "--no-fit", "--out",
                                     str(disk / "g")], capsys)
        assert "Traceback" not in err
        assert code == 1, err
        assert "error: cannot write the report" in err
        assert "disk full" in err
        assert not (disk / "g").exists()
        assert _leftovers(disk) == []
