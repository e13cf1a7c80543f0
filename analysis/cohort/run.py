"""A cohort's sessions analysed on an executor, through the cache: each session file is one
task (a path in, a ``SessionAnalysis`` of ~50 kB out), so the same task runs in this process,
on local workers or on a Dask cluster, and gives the same numbers on each.

A worker holds one session at a time, and of it one placement's samples at a time (see
``analysis.trials.extract_windows``): its memory is bounded by the largest placement of the
largest session, whatever the cohort's size. Each task reports its worker's peak resident
memory, so the run can state it.
"""

from __future__ import annotations

import os
import socket
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import (
    BrokenExecutor,
    Executor,
    Future,
    ProcessPoolExecutor,
    ThreadPoolExecutor,
    as_completed,
    wait,
)
from dataclasses import dataclass, field, replace
from typing import Any

from analysis.cohort.cache import SessionCache, file_digest
from analysis.cohort.executor import ExecutorError, SerialExecutor, default_jobs


@dataclass
class CohortRun:
    """The per-session analyses of a cohort, in the order the files were given."""

    analyses: list[Any]  #: SessionAnalysis, one per file
    computed: int = 0  #: sessions analysed in this run
    cached: int = 0  #: sessions taken from the cache
    corrupt: int = 0  #: cache entries found corrupt (and recomputed)
    worker_peak_rss: int = 0  #: bytes, the largest peak resident memory of a worker
    inline: bool = False  #: analysed in this process (a single session to analyse)
    seconds: float = 0.0
    warnings: list[str] = field(default_factory=list)


def vm_hwm_bytes(pid: int | str = "self") -> int | None:
    """A live process's peak resident memory since it started (Linux's ``VmHWM``, bytes);
    None where there is no ``/proc`` or once the process is gone."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024  # kB
    except (OSError, ValueError, IndexError):
        return None
    return None


def peak_rss_bytes() -> int:
    """This process's peak resident memory so far (bytes): ``vm_hwm_bytes``, the peak of the
    process's own memory since it started. Not ``ru_maxrss``: a process started by another
    inherits that one's peak in it (Linux carries it across ``exec``), so a worker started
    from a large process (a notebook, a test run) would report the parent's peak as its own.
    ``ru_maxrss`` only where there is no ``/proc``."""
    own = vm_hwm_bytes()
    if own is not None:
        return own
    import resource

    peak = int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    return peak if sys.platform == "darwin" else peak * 1024  # bytes on macOS, KiB elsewhere


def analyze_task(path: str) -> tuple[Any, int]:
    """The per-session task: analyse ``path``; returns the analysis and the worker's peak RSS."""
    from analysis.trials import AnalysisError, analyze_session

    if not os.path.exists(path):
        raise AnalysisError(f"{path}: not found on worker {socket.gethostname()} (on a "
                            "cluster, the sessions must be on a filesystem that every worker "
                            "sees at the same path)")
    # one process per session here: the workers already take a core each (no helper)
    return analyze_session(path, helper=None), peak_rss_bytes()


def _raise_first_failure(pending: dict[Future[Any], int], paths: Sequence[str]) -> None:
    """Cancel what is queued, wait for what runs, and raise the error of the first file (in
    the order given) that failed: the message does not depend on which worker was faster."""
    for fut in pending:
        fut.cancel()
    wait([f for f in pending if not f.cancelled()])
    failed = sorted((i, f) for f, i in pending.items()
                    if not f.cancelled() and f.exception() is not None)
    i, fut = failed[0]
    exc = fut.exception()
    assert exc is not None
    if isinstance(exc, BrokenExecutor) or type(exc).__name__ == "KilledWorker":  # Dask's
        raise ExecutorError(f"a worker process died while analysing {paths[i]} (out of "
                            "memory? try fewer --jobs)") from None
    raise exc


def _digests(paths: Sequence[str], cache: SessionCache) -> list[str]:
    """Each file's content hash ("" without a cache, or for what is not a file), hashed on
    as many threads as there are cores (hashlib releases the GIL)."""
    if cache.root is None:
        return [""] * len(paths)

    def one(p: str) -> str:
        return file_digest(p) if os.path.isfile(p) else ""

    with ThreadPoolExecutor(max_workers=default_jobs()) as pool:
        return list(pool.map(one, paths))


#: progress(path, analysis, from_cache) after each session
Progress = Callable[[str, Any, bool], None]


def analyze_sessions(paths: Sequence[str], ex: Executor, cache: SessionCache,
                     progress: Progress | None = None) -> CohortRun:
    """Analyse ``paths`` on ``ex``, taking what the cache holds; results in ``paths`` order.

    A worker's error (``AnalysisError`` for a file that cannot be analysed) is raised here,
    after the tasks still queued are cancelled.
    """
    t0 = time.monotonic()
    out: list[Any] = [None] * len(paths)
    run = CohortRun(out)
    keys: dict[int, tuple[str, str]] = {}
    for i, (p, content) in enumerate(zip(paths, _digests(paths, cache), strict=True)):
        key = cache.key(content) if content else ""
        hit = cache.get(key) if key else None
        if hit is None:
            keys[i] = (key, content)
            continue
        # the same content under another name: the analysis names the file given now
        out[i] = replace(hit, sources=[p])
        run.cached += 1
        if progress:
            progress(p, out[i], True)
    if len(keys) == 1 and isinstance(ex, ProcessPoolExecutor):
        ex = SerialExecutor()  # one session to analyse: not worth starting a worker
        run.inline = True
    pending: dict[Future[tuple[Any, int]], int] = {ex.submit(analyze_task, paths[i]): i
                                                   for i in keys}
    try:
        for fut in as_completed(pending):
            i = pending[fut]
            if fut.exception() is not None:
                _raise_first_failure(pending, paths)
            an, rss = fut.result()
            out[i] = an
            run.computed += 1
            run.worker_peak_rss = max(run.worker_peak_rss, rss)
            key, content = keys[i]
            if key:
                cache.put(key, content, an)
            if progress:
                progress(paths[i], an, False)
    finally:
        for fut in pending:
            fut.cancel()
    run.corrupt = cache.stats.corrupt
    if run.corrupt:
        run.warnings.append(f"{run.corrupt} cache entr{'y was' if run.corrupt == 1 else 'ies were'}"
                            " corrupt and recomputed")
    run.seconds = time.monotonic() - t0
    return run
