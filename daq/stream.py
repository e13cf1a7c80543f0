"""The items that flow from the sensors to their subscribers (recorder, dashboard, runner).

Data flows one way: sensor bytes -> ``RawChunk`` -> decoded ``SampleBatch`` -> subscribers.
The runner adds ``Event`` and ``Health`` items to the same stream. Every time is an integer
number of nanoseconds on the session clock (``daq.clock``), which is the host monotonic clock
on a real rig and a simulated clock in ``--fast`` runs.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from daq.events import Event as Event  # a stream item; the event grammar is daq.events

if TYPE_CHECKING:  # annotations only: the CLIs import this module at start, numpy is not due
    import numpy as np
    from numpy.typing import NDArray

log = logging.getLogger(__name__)

#: The four sensor placements of the rig, in the order used everywhere.
PLACEMENTS: tuple[str, ...] = ("forehead", "backhead", "seat", "plate")
#: The two head sensors; the study's head STHT is the mean of theirs (``daq.dsp.estimators``).
HEAD_PLACEMENTS: tuple[str, ...] = ("forehead", "backhead")

#: Column names and units of decoded samples. Absent columns are simply not in a batch.
SAMPLE_UNITS: dict[str, str] = {
    "ax": "g", "ay": "g", "az": "g",
    "wx": "deg/s", "wy": "deg/s", "wz": "deg/s",
    "roll": "deg", "pitch": "deg", "yaw": "deg",
    "temp_c": "degC",
}


@dataclass(frozen=True)
class RawChunk:
    """Bytes exactly as one read (serial) or one notification (BLE) delivered them."""

    placement: str
    t_host_ns: int  #: session-clock time at which the read returned, ns
    data: bytes


@dataclass(frozen=True)
class SampleBatch:
    """A batch of decoded samples of one sensor (10-100 ms), as column arrays.

    ``t_ns`` holds the per-sample times rebuilt by the sample-time model (``daq.sample_times``);
    ``first_index`` is the index of the first sample in the sensor's stream since the
    session started, so consecutive batches of one sensor tile the index range.
    """

    placement: str
    first_index: int
    t_ns: NDArray[np.int64]
    columns: dict[str, NDArray[np.float32]]

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


@dataclass(frozen=True)
class Health:
    """Health of one sensor over the last reporting interval (about 1 s)."""

    placement: str
    t_ns: int
    configured_hz: float
    delivered_hz: float
    frames: int  #: valid frames since start
    checksum_errors: int  #: since start
    skipped_bytes: int  #: since start
    suspected_drops: int  #: since start, from the sample-time model
    connected: bool
    battery_v: float | None = None
    message: str = ""  #: a warning in words an operator understands, or ""


StreamItem = RawChunk | SampleBatch | Event | Health
Subscriber = Callable[[StreamItem], None]


class Bus:
    """Fans stream items out to subscribers.

    A subscriber that raises is detached with a warning: the dashboard dying must never
    disturb the recorder. Subscribers marked ``critical`` (the recorder) re-raise instead,
    so that a full disk stops the run with a clear message.
    """

    def __init__(self) -> None:
        self._subs: list[tuple[Subscriber, bool, str]] = []
        self.warnings: list[str] = []

    def subscribe(self, sub: Subscriber, *, critical: bool = False, name: str = "") -> None:
        self._subs.append((sub, critical, name or getattr(sub, "__name__", repr(sub))))

    def publish(self, item: StreamItem) -> None:
        for entry in list(self._subs):
            sub, critical, name = entry
            try:
                sub(item)
            except Exception as exc:
                if critical:
                    raise
                msg = f"{name} stopped after an error and was detached: {exc}"
                log.warning(msg)
                self.warnings.append(msg)
                self._subs.remove(entry)
