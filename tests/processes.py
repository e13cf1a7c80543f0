"""What a test or a benchmark reads of processes on Linux (``/proc``)."""

from __future__ import annotations

from analysis.cohort.run import vm_hwm_bytes


def children(pid: int) -> list[int]:
    """The ids of ``pid``'s child processes (none once it is gone)."""
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(x) for x in f.read().split()]
    except OSError:
        return []


def peak_mb(pid: int | str = "self") -> float | None:
    """A live process's peak resident memory so far (``VmHWM``, MB), None once it is gone."""
    peak = vm_hwm_bytes(pid)
    return None if peak is None else peak / 2**20


def reset_peak() -> None:
    """Start this process's peak resident memory afresh from what it holds now (Linux >= 4.0).

    A benchmark that has held large arrays must do this before it starts a command whose peak
    it reads: Linux carries the parent's peak into the child's ``ru_maxrss`` across ``exec``,
    so the command would otherwise report this process's peak as its own (and a peak measured
    in this process would be that of everything it ran before)."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
