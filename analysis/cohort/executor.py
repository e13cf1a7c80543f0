"""Where a cohort's per-session tasks run: in this process (``--jobs 1``), on a pool of local
worker processes (``--jobs N``), or on a Dask cluster (``--scheduler tcp://HOST:8786``).

All three are a ``concurrent.futures.Executor``, so one loop submits the same task functions
to each and gathers them as they complete. Only the standard library is imported here; Dask is
imported on its own path only.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from typing import Any, TypeVar

T = TypeVar("T")

#: Numerical libraries' own threads, pinned to one per worker process: N processes with two
#: spinning BLAS threads each on N cores oversubscribe them (Dask's nanny does the same).
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
#: Modules a local worker has imported before its first task (the fork server preloads them).
PRELOAD = ("analysis.trials",)
#: How long ``--scheduler`` waits for the scheduler to answer.
CONNECT_TIMEOUT_S = 10.0


class ExecutorError(Exception):
    """The executor cannot be set up (the message says why, for the operator)."""


#: A worker's peak resident memory for a session file of S bytes, about BASE + PER_BYTE x S:
#: fitted to two measured points (``analyze_task``'s own peak: a 33 MB demo session 171-177
#: MiB, the 486 MB full study 698 MiB), rounded up (the estimate is 201 and 762 MiB).
WORKER_BASE_BYTES = 160 * 2**20
WORKER_PER_FILE_BYTE = 1.3


def worker_memory_bytes(largest_file_bytes: int) -> int:
    """The memory one local worker needs for the largest session of a cohort (estimate)."""
    return int(WORKER_BASE_BYTES + WORKER_PER_FILE_BYTE * largest_file_bytes)


def available_memory_bytes() -> int | None:
    """The memory the system can give without swapping (Linux ``MemAvailable``), or None."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def fit_jobs(jobs: int, per_worker: int, available: int | None) -> tuple[int, str]:
    """At most as many workers as the memory holds (at least one); and why, when fewer."""
    if available is None or jobs <= 1 or jobs * per_worker <= available:
        return jobs, ""
    n = max(1, available // per_worker)
    return n, (f"{jobs} workers would need about {jobs * per_worker / 2**30:.1f} GiB "
               f"({per_worker / 2**30:.1f} GiB each for these sessions) and "
               f"{available / 2**30:.1f} GiB is available: running {n}")


def default_jobs() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class SerialExecutor(Executor):
    """Runs each task at once, in this process: the serial path behind the same interface."""

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> Future[T]:
        fut: Future[T] = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # re-raised by fut.result(), as a pool would
            fut.set_exception(exc)
        return fut


def process_pool(jobs: int) -> ProcessPoolExecutor:
    """``jobs`` local worker processes, started warm (fork server, analysis preloaded), each
    with one BLAS thread."""
    for var in THREAD_VARS:
        os.environ.setdefault(var, "1")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(PRELOAD))
    return ProcessPoolExecutor(max_workers=jobs, mp_context=ctx)


@contextlib.contextmanager
def dask_executor(address: str, *, timeout_s: float | None = None) -> Iterator[Executor]:
    """Tasks on the Dask cluster whose scheduler is at ``address`` (``tcp://HOST:8786``)."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise ExecutorError("--scheduler needs Dask: pip install 'wbv-lab[cluster]'") from None
    try:
        client = Client(address,  # type: ignore[no-untyped-call]
                        timeout=CONNECT_TIMEOUT_S if timeout_s is None else timeout_s,
                        set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ExecutorError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    try:
        try:
            client.get_versions(check=True)
        except ValueError as exc:  # a version mismatch between client, scheduler and workers
            raise ExecutorError(f"the Dask cluster at {address} runs other versions than this "
                                f"installation: {exc}") from None
        if not client.scheduler_info().get("workers"):
            raise ExecutorError(f"the Dask scheduler at {address} has no workers")
        # pure=False: a session file may change between two runs under the same path
        yield client.get_executor(pure=False)  # type: ignore[no-untyped-call]
    finally:
        logging.getLogger("distributed").setLevel(logging.ERROR)  # no shutdown chatter
        client.close()  # type: ignore[no-untyped-call]


@contextlib.contextmanager
def executor(jobs: int | None = None, scheduler: str | None = None) -> Iterator[Executor]:
    """The executor for ``--jobs`` / ``--scheduler``: Dask when a scheduler is given, else
    ``jobs`` local processes (all cores when None), else (one job) this process."""
    if scheduler:
        with dask_executor(scheduler) as ex:
            yield ex
        return
    n = default_jobs() if jobs is None else jobs
    if n < 1:
        raise ExecutorError(f"--jobs must be at least 1 (got {n})")
    if n == 1:
        yield SerialExecutor()
        return
    pool = process_pool(n)
    try:
        yield pool
    finally:
        pool.shutdown(wait=True, cancel_futures=True)

