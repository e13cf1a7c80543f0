"""What a test or a benchmark reads of other processes on Linux (``/proc``)."""

from __future__ import annotations


def children(pid: int) -> list[int]:
    """The ids of ``pid``'s child processes (none once it is gone)."""
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(x) for x in f.read().split()]
    except OSError:
        return []
