"""A cohort on an executor: the parallel and Dask paths give the serial path's statistics
exactly; the per-session cache is keyed by content, version and settings and never trusts a
corrupt entry; the trials dataset reads back as the per-session tables."""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from analysis import trials as trials_mod
from analysis.cli import app
from analysis.cohort.cache import ANALYSIS_CODE, MAGIC, SessionCache
from analysis.cohort.dataset import KEYS, write_trials_dataset
from analysis.cohort.executor import SerialExecutor, executor
from analysis.cohort.run import analyze_sessions
from analysis.statistics import GroupAnalysis, analyze_group
from tests.analysis.synth import write_session

FACTOR = {"a0": 1.0, "a1": 0.8, "a2": 0.9}


def _transfer(seed: int):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    level = 1.5 + 0.3 * rng.random()
    jitter = {p: 1 + 0.02 * rng.normal() for p in FACTOR}
    return lambda post, f: complex(level * FACTOR[post] * jitter[post] * (0.8 + 0.1 * f))


def _write(d: Path, s: int) -> Path:
    return write_session(d / f"S{s}.mcap", _transfer(s), postures=tuple(FACTOR),
                         freqs=(2.0, 3.0, 4.0), fs=100.0, hold_s=3.0, subject=f"S{s}", seed=s)


@pytest.fixture(scope="module")
def cohort(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    d = tmp_path_factory.mktemp("cohort")
    return [str(_write(d, s)) for s in range(1, 6)]


@pytest.fixture(scope="module")
def serial(cohort: list[str]) -> GroupAnalysis:
    """Today's serial path: analyze_group on the paths, one after another in this process."""
    return analyze_group(cohort, fit_model=False)


@contextlib.contextmanager
def local_cluster() -> Iterator[Any]:
    """Two Dask worker processes, every socket on 127.0.0.1 (forkserver: a fast start)."""
    distributed = pytest.importorskip("distributed")
    dask = pytest.importorskip("dask")
    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}), \
            distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                     host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                     memory_limit="2GiB", silence_logs=logging.ERROR) as cluster:
        yield cluster


def _assert_same_statistics(a: GroupAnalysis, b: GroupAnalysis) -> None:
    for name in ("curves", "subject_peaks", "tests", "per_frequency", "model"):
        pd.testing.assert_frame_equal(getattr(a, name), getattr(b, name), check_exact=True)
    assert a.pearson.keys() == b.pearson.keys()
    for k in a.pearson:
        va, vb = a.pearson[k], b.pearson[k]
        if isinstance(va, pd.DataFrame):
            pd.testing.assert_frame_equal(va, vb, check_exact=True)
        else:
            np.testing.assert_array_equal(np.asarray(va, dtype=object),
                                          np.asarray(vb, dtype=object))
    assert list(a.subjects) == list(b.subjects)
    assert a.warnings == b.warnings


def test_two_local_workers_give_the_serial_statistics_exactly(
        cohort: list[str], serial: GroupAnalysis) -> None:
    with executor(jobs=2) as ex:
        assert not isinstance(ex, SerialExecutor)
        run = analyze_sessions(cohort, ex, SessionCache(None))
    assert run.computed == len(cohort)
    assert run.cached == 0
    assert [a.sources for a in run.analyses] == [[p] for p in cohort]
    assert run.worker_peak_rss > 10 * 2**20  # a worker's own figure, in bytes
    _assert_same_statistics(analyze_group(run.analyses, fit_model=False), serial)


def test_dask_local_cluster_gives_the_serial_statistics_exactly(
        cohort: list[str], serial: GroupAnalysis) -> None:
    with local_cluster() as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        with executor(scheduler=cluster.scheduler_address) as ex:
            run = analyze_sessions(cohort, ex, SessionCache(None))
    assert run.computed == len(cohort)
    _assert_same_statistics(analyze_group(run.analyses, fit_model=False), serial)


def test_an_unreachable_scheduler_is_one_clear_error(tmp_path: Path, cohort: list[str],
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from analysis.cohort import executor as ex_mod

    monkeypatch.setattr(ex_mod, "CONNECT_TIMEOUT_S", 0.5)
    res = CliRunner().invoke(app, ["group", *cohort[:2], "--no-fit", "--out",
                                   str(tmp_path / "g"), "--scheduler", "tcp://127.0.0.1:9"])
    assert res.exit_code == 2
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in res.output


def _text(output: str) -> str:
    """The output with its line breaks (80-column wrapping) as spaces."""
    return " ".join(output.split())


def _run(paths: list[str], cache: SessionCache) -> Any:
    return analyze_sessions(paths, SerialExecutor(), cache)


def test_cache_is_keyed_by_content_not_name_or_mtime(tmp_path: Path, cohort: list[str],
                                                     serial: GroupAnalysis) -> None:
    root = tmp_path / "cache"
    first = _run(cohort, SessionCache(root))
    assert (first.computed, first.cached) == (len(cohort), 0)
    again = _run(cohort, SessionCache(root))
    assert (again.computed, again.cached) == (0, len(cohort))
    _assert_same_statistics(analyze_group(again.analyses, fit_model=False), serial)
    # a touched file and a copy under another name are the same content: hits
    os.utime(cohort[0], (1, 1))
    copy = tmp_path / "renamed.mcap"
    shutil.copyfile(cohort[1], copy)
    moved = _run([cohort[0], str(copy)], SessionCache(root))
    assert (moved.computed, moved.cached) == (0, 2)
    assert moved.analyses[1].sources == [str(copy)]  # the analysis names the file given now
    # a changed file (a re-recorded subject) misses, and only that one is analysed again
    edited = write_session(tmp_path / "S1.mcap", _transfer(1), postures=tuple(FACTOR),
                           freqs=(2.0, 3.0, 4.0), fs=100.0, hold_s=3.0, subject="S1", seed=99)
    added = _run([str(edited), *cohort[1:]], SessionCache(root))
    assert (added.computed, added.cached) == (1, len(cohort) - 1)


def test_a_changed_setting_or_version_invalidates(tmp_path: Path, cohort: list[str],
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    root = tmp_path / "cache"
    _run(cohort[:2], SessionCache(root))
    assert _run(cohort[:2], SessionCache(root)).cached == 2
    monkeypatch.setattr(trials_mod, "COHERENCE_MIN", 0.8)
    changed = SessionCache(root)
    assert changed.settings["analysis.trials.COHERENCE_MIN"] == 0.8
    assert _run(cohort[:2], changed).computed == 2
    monkeypatch.undo()
    assert _run(cohort[:2], SessionCache(root)).cached == 2  # the old entries are still there
    other = SessionCache(root, version="0.0.0+another-build")
    assert _run(cohort[:2], other).computed == 2
    # the group's settings are not the session's: --no-fit and --fit share the entries
    out = tmp_path / "g"
    res = CliRunner().invoke(app, ["group", *cohort[:2], "--fit", "--jobs", "1", "--out",
                                   str(out), "--cache", str(root)])
    assert res.exit_code == 0, res.output
    assert "0 session(s) analysed, 2 from the cache" in _text(res.output)


@pytest.mark.parametrize("damage", ["flip_payload", "truncate", "garbage", "other_key"])
def test_a_corrupt_entry_is_recomputed_never_trusted(tmp_path: Path, cohort: list[str],
                                                     damage: str) -> None:
    root = tmp_path / "cache"
    cache = SessionCache(root)
    good = _run(cohort[:1], cache).analyses[0]
    (entry,) = root.glob("*/*.pkl")
    data = entry.read_bytes()
    assert data.startswith(MAGIC)
    if damage == "flip_payload":
        data = data[:-100] + bytes([data[-100] ^ 0xFF]) + data[-99:]
    elif damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "garbage":
        data = b"not a cache entry"
    else:  # a valid entry of another session copied over this one
        other = SessionCache(tmp_path / "other")
        _run(cohort[1:2], other)
        data = next((tmp_path / "other").glob("*/*.pkl")).read_bytes()
    entry.write_bytes(data)
    again = _run(cohort[:1], SessionCache(root))
    assert (again.computed, again.cached, again.corrupt) == (1, 0, 1)
    assert "corrupt" in again.warnings[0]
    assert again.analyses[0].trials_frame().equals(good.trials_frame())
    assert again.analyses[0].subject == "S1"
    assert _run(cohort[:1], SessionCache(root)).cached == 1  # the entry was rewritten


def test_trials_dataset_reads_back_as_the_per_session_tables(tmp_path: Path,
                                                             cohort: list[str]) -> None:
    import pyarrow.dataset as pads

    analyses = _run(cohort, SessionCache(None)).analyses
    target = write_trials_dataset(analyses, tmp_path / "trials")
    parts = sorted(p.relative_to(target).as_posix() for p in target.rglob("*.parquet"))
    assert parts == [f"subject=S{s}/part-0.parquet" for s in range(1, 6)]
    # pandas (the README's example), one call for the whole cohort
    df = pd.read_parquet(target)
    assert set(df.columns) >= set(KEYS)
    for an in analyses:
        per = an.trials_frame()
        got = df[df["subject"] == an.subject].drop(columns=list(KEYS))[list(per.columns)]
        pd.testing.assert_frame_equal(got.reset_index(drop=True), per, check_exact=True)
        assert set(df[df["subject"] == an.subject]["protocol"]) == {"synth"}
        assert set(df[df["subject"] == an.subject]["source"]) == {Path(an.sources[0]).name}
    # pyarrow with the Hive partitioning: the subject column comes from the folder names
    table = pads.dataset(target, format="parquet", partitioning="hive").to_table()
    assert table.num_rows == sum(len(a.trials) for a in analyses)
    # written again with one subject fewer: no partition is left behind
    write_trials_dataset(analyses[1:], target)
    assert sorted(pd.read_parquet(target)["subject"].unique()) == [f"S{s}" for s in range(2, 6)]


def test_readme_duckdb_example_runs(tmp_path: Path, cohort: list[str]) -> None:
    duckdb = pytest.importorskip("duckdb")
    analyses = _run(cohort, SessionCache(None)).analyses
    write_trials_dataset(analyses, tmp_path / "trials")
    sql = ("SELECT subject, posture, avg(stht_lockin_head) AS lockin_head FROM "
           "read_parquet('trials/*/*.parquet', hive_partitioning = true) WHERE usable "
           "GROUP BY ALL ORDER BY ALL")
    readme = (Path(__file__).parents[2] / "README.md").read_text()
    assert sql in readme.replace("\n", " ").replace("  ", " ")
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        got = duckdb.sql(sql).df()
    finally:
        os.chdir(cwd)
    assert len(got) == 5 * len(FACTOR)
    s1 = analyses[0].trials_frame()
    want = s1[s1.usable & (s1.posture == "a1")]["stht_lockin_head"].mean()
    row = got[(got.subject == "S1") & (got.posture == "a1")]
    assert float(row["lockin_head"].iloc[0]) == pytest.approx(want, rel=1e-12)


def test_group_command_in_parallel_writes_report_dataset_and_cache(tmp_path: Path,
                                                                   cohort: list[str]) -> None:
    out = tmp_path / "g"
    res = CliRunner().invoke(app, ["group", *cohort, "--no-fit", "--jobs", "2", "--out",
                                   str(out)])
    assert res.exit_code == 0, res.output
    assert f"{len(cohort)} session(s) analysed, 0 from the cache" in _text(res.output)
    assert "2 worker(s)" in _text(res.output)
    assert "worker peak memory" in _text(res.output)
    assert (out / "group_report.html").exists()
    assert len(pd.read_parquet(out / "trials")) == 5 * 3 * len(FACTOR)
    assert list((tmp_path / ".analysis-cache").glob("*/*.pkl"))  # beside the output
    res = CliRunner().invoke(app, ["group", *cohort, "--no-fit", "--jobs", "2", "--out",
                                   str(out)])
    assert f"0 session(s) analysed, {len(cohort)} from the cache" in _text(res.output)


def test_cohort_modules_import_no_heavy_library() -> None:
    code = ("import sys, analysis.cohort.executor, analysis.cohort.cache, analysis.cohort.run, "
            "analysis.cohort.dataset; heavy = {'numpy', 'pandas', 'scipy', 'pyarrow', 'dask', "
            "'distributed', 'matplotlib', 'mcap'} & set(sys.modules); print(sorted(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.slow
def test_demo_cohort_same_statistics_serial_local_and_dask(tmp_path: Path) -> None:
    """Three subjects of the demo protocol, recorded through the executor as the demo does."""
    from analysis.demo import record_cohort

    with executor(jobs=2) as ex:
        paths = [str(p) for p in record_cohort(ex, [1, 2, 3], tmp_path)]
        local = analyze_sessions(paths, ex, SessionCache(None)).analyses
    serial = analyze_group(paths)
    _assert_same_statistics(analyze_group(local), serial)
    with local_cluster() as cluster, executor(scheduler=cluster.scheduler_address) as ex:
        remote = analyze_sessions(paths, ex, SessionCache(None)).analyses
    _assert_same_statistics(analyze_group(remote), serial)


def test_cache_key_covers_all_the_code_a_session_analysis_runs() -> None:
    code = ("import sys, analysis.trials, daq.session; print(' '.join(m for m in sys.modules "
            "if m.split('.')[0] in ('analysis', 'daq', 'protocols')))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True).stdout.split()
    uncovered = [m for m in loaded if m not in ("analysis", "daq")
                 and not any(m == c or m.startswith(c + ".") for c in ANALYSIS_CODE)]
    assert not uncovered, f"the cache key does not cover {uncovered}: add them to ANALYSIS_CODE"


def test_local_workers_are_as_many_as_the_memory_holds() -> None:
    from analysis.cohort.executor import fit_jobs, worker_memory_bytes

    full_study = worker_memory_bytes(486_000_000)  # measured peak: 698 MiB
    assert 698 * 2**20 <= full_study <= 1.3 * 698 * 2**20
    demo = worker_memory_bytes(33_200_000)  # measured peak: 171-177 MiB
    assert 177 * 2**20 <= demo <= 1.3 * 177 * 2**20
    assert fit_jobs(4, full_study, 16 * 2**30) == (4, "")
    n, why = fit_jobs(4, full_study, 1600 * 2**20)
    assert n == 2
    assert "running 2" in why
    assert fit_jobs(4, full_study, 2**20)[0] == 1  # never fewer than one
    assert fit_jobs(2, full_study, None) == (2, "")  # unknown: as asked


@pytest.mark.skipif(sys.platform != "linux", reason="Linux's /proc: elsewhere ru_maxrss is read")
def test_a_workers_peak_memory_is_its_own_not_its_parents() -> None:
    """Linux carries a parent's peak memory into ``ru_maxrss`` across ``exec``: a process
    started from this (large) one must still report its own peak."""
    big = bytearray(512 << 20)
    big[:: 1 << 12] = b"x" * len(big[:: 1 << 12])  # every page touched: this process's peak
    del big
    code = "from analysis.cohort.run import peak_rss_bytes; print(peak_rss_bytes())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[2])
    assert 10 << 20 < int(out.stdout) < 256 << 20


def test_a_worker_that_dies_is_one_clear_error(cohort: list[str]) -> None:
    from concurrent.futures import Future
    from concurrent.futures.process import BrokenProcessPool

    from analysis.cohort.executor import ExecutorError

    class Dying(SerialExecutor):
        def submit(self, fn, /, *args, **kwargs):  # type: ignore[no-untyped-def]
            fut: Future[Any] = Future()
            fut.set_exception(BrokenProcessPool("a child process terminated abruptly"))
            return fut

    with pytest.raises(ExecutorError, match=r"worker process died while analysing .*S1\.mcap"):
        analyze_sessions(cohort[:2], Dying(), SessionCache(None))
