"""One placement's samples read back from a session file, as a table: per-sample times and
columns, with the batches they came in.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pandas (~1 s to import on a busy machine) only for to_pandas: not for info
    import pandas as pd


class SampleTable:
    """Samples of one sensor: per-sample times (ns), sample indices and float32 columns.

    ``index`` (each sample's index in the sensor's stream) is computed when first asked for,
    from each batch's first index: a 3-hour table does not carry 150 MB it rarely needs.
    """

    def __init__(self, t_ns: np.ndarray[Any, np.dtype[np.int64]],
                 columns: dict[str, np.ndarray[Any, np.dtype[np.float32]]],
                 index: np.ndarray[Any, np.dtype[np.int64]] | None = None, *,
                 batches: tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]] | None = None
                 ) -> None:
        self.t_ns = t_ns
        self.columns = columns
        self._index = index
        self._batches = batches  # (first index, samples) per batch

    @property
    def index(self) -> np.ndarray[Any, np.dtype[np.int64]]:
        if self._index is None:
            if self._batches is None:
                self._index = np.empty(0, dtype=np.int64)
            else:
                first, n = self._batches
                ends = np.cumsum(n)
                self._index = (np.repeat(first - (ends - n), n)
                               + np.arange(int(ends[-1]) if ends.size else 0))
        return self._index

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def to_pandas(self) -> pd.DataFrame:
        """Table with ``t_ns``, ``index`` and one column per channel (units: SAMPLE_UNITS)."""
        import pandas as pd

        data: dict[str, Any] = {"t_ns": self.t_ns}
        if len(self.index) == len(self.t_ns):
            data["index"] = self.index
        data.update(self.columns)
        return pd.DataFrame(data)


GROUP_BYTES = 32 << 20  # decompressed chunk data handled per vectorised pass


def sample_table(names: tuple[str, ...], parts: list[tuple[Any, Any]], firsts: list[Any],
           counts: list[Any]) -> SampleTable:
    """One table of the parts, each copied once into its final array."""
    total = sum(int(t.shape[0]) for t, _b in parts)
    t_ns = np.empty(total, dtype=np.int64)
    block = np.empty((len(names), total), dtype=np.float32)
    pos = 0
    while parts:
        t, b = parts.pop(0)  # each part is released once copied
        t_ns[pos : pos + t.shape[0]] = t
        block[:, pos : pos + t.shape[0]] = b
        pos += int(t.shape[0])
    batches = ((np.concatenate(firsts), np.concatenate(counts)) if firsts
               else (np.empty(0, np.int64), np.empty(0, np.int64)))
    return SampleTable(t_ns, {name: block[i] for i, name in enumerate(names)}, batches=batches)
