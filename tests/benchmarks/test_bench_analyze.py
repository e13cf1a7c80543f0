"""Benchmark: ``analyze`` and ``daq info`` on a full study file, beside their floors.

The session (protocols/paper.toml: 108 trials at 1.6 kHz, 4 sensors, ~3.2 h) is recorded once
with ``daq run paper --rig sim:3 --fast --yes --subject S01`` (~2 min) and cached as
``out/bench/paper-v3.mcap`` (format 3); delete it to record it again. Then, interleaved so
that the load of this shared machine hits all alike, each ``REPEATS`` times (medians):

- floor: decompressing every chunk of the file (in this process, zstd only, no parsing);
- ``analyze paper-v3.mcap --out DIR`` as a subprocess, as a user runs it (interpreter start,
  imports, the full report; a helper process when a core is free: ``analysis.split``), its
  wall time and the peak RSS of its process tree: the command's own (``os.wait4``; this
  process's peak is reset first, or Linux would carry it into the command's) plus its
  helper process's (its ``VmHWM``, read every 20 ms while it runs), the sum of the two peaks
  (pages the two share counted twice: an upper bound);
- the same with ``--jobs 2`` (two processes, always) and ``--jobs 1`` (one), in the same run;
- ``daq info paper-v3.mcap`` as a subprocess, and ``daq --help`` (the start-up floor of
  every ``daq`` command) in the same run.

Targets (issue 10, section 3): analyze <= 1.5x the decompression floor (bar 3x) and <= 1 GB
peak (of the process tree); daq info <= 1 s.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zstandard
from mcap.reader import make_reader

from tests.processes import children, peak_mb, reset_peak

REPEATS = 3
RATIO_TARGET = 1.5
RATIO_BAR = 3.0
RSS_TARGET_MB = 1024.0
INFO_TARGET_S = 1.0
ROOT = Path(__file__).resolve().parents[2]
CACHE = ROOT / "out" / "bench" / "paper-v3.mcap"


@pytest.fixture(scope="module")
def paper_session() -> Path:
    """The cached full study session, recorded on first use."""
    if CACHE.exists() and CACHE.stat().st_size > 100e6:
        return CACHE
    CACHE.parent.mkdir(parents=True, exist_ok=True)
    part = CACHE.with_name("paper-v3.part.mcap")
    part.unlink(missing_ok=True)
    subprocess.run([sys.executable, "-m", "daq", "run", "paper", "--rig", "sim:3", "--subject",
                    "S01", "--fast", "--yes", "--out", str(part)], check=True,
                   capture_output=True, cwd=ROOT)
    # Renamed only when complete, so an interrupted recording is never taken as the cache.
    part.replace(CACHE)
    return CACHE


def _decompress_all(path: Path) -> tuple[float, int, int]:
    """Seconds to decompress every chunk (chunk records read through the summary), the
    number of chunks and the uncompressed bytes."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        zstd = zstandard.ZstdDecompressor()
        t = time.perf_counter()
        total = 0
        for ci in indexes:
            f.seek(ci.chunk_start_offset + 9 + 8 + 8 + 8 + 4)
            clen = int.from_bytes(f.read(4), "little")
            f.seek(clen, os.SEEK_CUR)
            n = int.from_bytes(f.read(8), "little")
            total += len(zstd.decompress(f.read(n)))
        return time.perf_counter() - t, len(indexes), total


def _read_as_analyze(path: Path) -> float:
    """Seconds to open the file and read what analyze reads (the session layer's share):
    events and trials, the seat's whole record, the other placements' steady windows (their
    three axes)."""
    from analysis.trials import AXES
    from daq.session import open_session

    t = time.perf_counter()
    s = open_session(path)
    spans = [(r.hold_start_ns, r.hold_end_ns) for r in s.trials()
             if r.status == "completed" and r.hold_start_ns is not None
             and r.hold_end_ns is not None]
    n = 0
    for p in s.placements:
        n += len(s.samples(p, spans=None if p == "seat" else spans, columns=AXES))
    assert n > 0
    return time.perf_counter() - t


def _timed(cmd: list[str]) -> tuple[float, float, float]:
    """Wall time (s) of one command run as a subprocess, its own peak RSS and the sum of its
    child processes' peaks (MB; a child's read every 20 ms while it runs)."""
    reset_peak()  # else the command's ru_maxrss would start at this process's peak
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
    peaks: dict[int, float] = {}
    done = threading.Event()

    def watch() -> None:
        while not done.is_set():
            for pid in children(proc.pid):
                mb = peak_mb(pid)
                if mb is not None:
                    peaks[pid] = max(peaks.get(pid, 0.0), mb)
            done.wait(0.02)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    _pid, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    done.set()
    watcher.join()
    err = proc.stderr.read().decode() if proc.stderr else ""
    if proc.stderr:
        proc.stderr.close()
    assert os.waitstatus_to_exitcode(status) == 0, err
    # ru_maxrss (KiB on Linux): the command's own peak, or a reaped child's if that was larger
    own = usage.ru_maxrss / 1024
    return wall, own, sum(peaks.values())


@pytest.mark.timeout(3600)
def test_bench_analyze_and_info_vs_their_floors(paper_session: Path, tmp_path: Path) -> None:
    py = sys.executable
    floor_s, read_s, info_s, help_s = [], [], [], []
    jobs = {"": "default", "2": "--jobs 2", "1": "--jobs 1"}
    wall: dict[str, list[float]] = {k: [] for k in jobs}
    own_mb: dict[str, list[float]] = {k: [] for k in jobs}
    helper_mb: dict[str, list[float]] = {k: [] for k in jobs}
    chunks = raw_bytes = 0
    for i in range(REPEATS):
        s, chunks, raw_bytes = _decompress_all(paper_session)
        floor_s.append(s)
        read_s.append(_read_as_analyze(paper_session))
        for j in jobs:
            w, own, theirs = _timed([py, "-m", "analysis", str(paper_session),
                                     *(["--jobs", j] if j else []), "--out",
                                     str(tmp_path / f"r{i}-{j}")])
            wall[j].append(w)
            own_mb[j].append(own)
            helper_mb[j].append(theirs)
        info_s.append(_timed([py, "-m", "daq", "info", str(paper_session)])[0])
        help_s.append(_timed([py, "-m", "daq", "--help"])[0])
    floor = statistics.median(floor_s)
    ana, two, one = (statistics.median(wall[j]) for j in jobs)
    tree_mb = {j: [a + b for a, b in zip(own_mb[j], helper_mb[j], strict=True)] for j in jobs}
    helped = sum(mb > 0 for mb in helper_mb[""])
    info, start = statistics.median(info_s), statistics.median(help_s)
    size_mb = paper_session.stat().st_size / 1e6

    def runs(v: list[float]) -> str:
        return ", ".join(f"{x:.2f}" for x in v)

    print(f"\nfull study file: {size_mb:.0f} MB, {chunks} chunks, {raw_bytes / 1e9:.2f} GB "
          f"uncompressed; medians of {REPEATS} on a shared machine")
    read = statistics.median(read_s)
    print(f"decompress every chunk (floor): {floor:.2f} s (runs {runs(floor_s)})")
    print(f"what analyze reads, in-process (open, trials, the seat's record, the others' "
          f"steady windows): "
          f"{read:.2f} s (runs {runs(read_s)}), {read / floor:.2f}x the floor")
    print(f"analyze, whole process: {ana:.2f} s (runs {runs(wall[''])}, with a helper in "
          f"{helped} of {REPEATS}); ratio {ana / floor:.2f}x the floor (target "
          f"{RATIO_TARGET:g}x, bar {RATIO_BAR:g}x); peak RSS of the tree "
          f"{max(tree_mb['']):.0f} MB (target {RSS_TARGET_MB:.0f} MB)")
    print(f"  --jobs 2 (two processes): {two:.2f} s (runs {runs(wall['2'])}), "
          f"{two / floor:.2f}x; peak RSS of the tree {max(tree_mb['2']):.0f} MB (the command "
          f"{max(own_mb['2']):.0f} MB + its helper {max(helper_mb['2']):.0f} MB)")
    print(f"  --jobs 1 (one process): {one:.2f} s (runs {runs(wall['1'])}), {one / floor:.2f}x; "
          f"peak RSS {max(own_mb['1']):.0f} MB; two processes {one / two:.2f}x as fast as one "
          f"in this run")
    print(f"daq info, whole process: {info:.2f} s (runs {runs(info_s)}; target "
          f"{INFO_TARGET_S:g} s); daq --help in the same run: {start:.2f} s "
          f"(runs {runs(help_s)}), so info's own work ~{info - start:.2f} s")
    assert ana / floor <= RATIO_BAR
    assert max(max(v) for v in tree_mb.values()) <= RSS_TARGET_MB
