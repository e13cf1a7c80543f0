"""The seat's vibration dose over a whole session (ISO 2631-1 Wk VDV): per trial attempt, in and
out of trials, and the live exposure guard's readings as recorded; merged across files.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from daq.dsp import iso2631
from daq.dsp.signals import G_M_S2
from daq.events import EventKind, Outcome

#: A pause in the seat's samples longer than this (s) splits its record for the session dose:
#: the weighting restarts after it and the time without samples is not counted.
RECORD_GAP_S = 1.0


@dataclass(frozen=True)
class AttemptDose:
    """One trial attempt's share of the seat's dose (VDV in m/s^1.75; times in s from the seat
    record's first sample; the hold's are NaN for an attempt that never reached its hold)."""

    trial_id: str
    attempt: int
    posture: str
    frequency_hz: float
    status: str
    start_s: float
    hold_start_s: float
    hold_end_s: float
    end_s: float
    vdv_attempt: float  #: prompt to trial_end: frequency lock, settle time and hold
    vdv_hold: float  #: the hold only


@dataclass(frozen=True)
class SessionExposure:
    """The seat's ISO 2631-1 Wk vibration dose over the session, and where it was received.

    VDVs in m/s^1.75; they add by fourth powers (``total⁴ = holds⁴ + outside_holds⁴``).
    ``holds``: inside the holds (settle time over to hold end) of every attempt, completed or
    not; ``outside_holds``: everything else the seat sensor recorded (prompts, frequency lock,
    settle time, motor ramps, rests). ``guard``: the live exposure guard's last reading in the
    file; ``carried``: the dose a resumed session carried over from its interrupted run (0
    otherwise), part of ``guard`` but not of this file's seat record. ``curve_*``: the
    cumulative VDV of the record once a second, and the guard's readings (s from the record's
    first sample).
    """

    total: float
    holds: float
    holds_completed: float
    outside_holds: float
    record_s: float  #: seconds of seat record (its first sample to its last, less gaps)
    gaps_s: float  #: seconds without seat samples between its first and last (not counted)
    guard: float = float("nan")
    carried: float = 0.0
    attempts: tuple[AttemptDose, ...] = ()
    t0_ns: int = 0  #: the seat record's first sample, session ns
    curve_t_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0), compare=False,
                                           repr=False)
    curve_vdv: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0), compare=False,
                                           repr=False)
    guard_t_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0), compare=False,
                                           repr=False)
    guard_vdv: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0), compare=False,
                                           repr=False)

    def share_pct(self, part: float) -> float:
        """Share of ``part`` (one of the VDVs) in the total dose ``Σ aw⁴ dt``, %."""
        return 100.0 * part**4 / self.total**4 if self.total > 0 else float("nan")

    def as_dict(self) -> dict[str, Any]:
        """The figures, the shares of the dose and the attempts, for summary.json."""
        d: dict[str, Any] = {k: getattr(self, k) for k in (
            "total", "holds", "holds_completed", "outside_holds", "record_s", "gaps_s", "guard",
            "carried")}
        d["holds_share_pct"] = self.share_pct(self.holds)
        d["outside_holds_share_pct"] = self.share_pct(self.outside_holds)
        d["attempts"] = [asdict(a) for a in self.attempts]
        return d


def seat_exposure(t_ns: NDArray[np.int64], ax: ArrayLike, ay: ArrayLike, az: ArrayLike,
                  records: Iterable[Any]) -> SessionExposure:
    """The seat's dose over its whole record (axes in g) and its split by the trial records.

    The record is projected on its mean gravity direction and weighted whole (a meter running
    from the first sample), so no filter start-up lands inside it except at its very start,
    where the seat is still; a pause over ``RECORD_GAP_S`` restarts the weighting.
    """
    return seat_dose(t_ns, [ax, ay, az], records)


def seat_dose(t_ns: NDArray[np.int64], axes: list[ArrayLike],
              records: Iterable[Any]) -> SessionExposure:
    """``seat_exposure`` taking the three axes in a list that it empties once they are
    projected: a caller that holds no other reference to them (``extract_windows``) has their
    memory back before the weighting, the run's largest work arrays, begins."""
    t = np.asarray(t_ns)
    cols = [np.asarray(c) for c in axes]
    axes.clear()
    g = np.array([float(np.mean(c, dtype=np.float64)) for c in cols])
    unit = g / float(np.linalg.norm(g))
    blk = 1 << 20  # record-sized work in blocks: a 3 h record is 18 M samples
    cuts = [int(i) + s + 1 for s in range(0, max(t.size - 1, 0), blk)
            for i in np.flatnonzero(np.diff(t[s:s + blk + 1]) > RECORD_GAP_S * 1e9)]
    bounds = [0, *cuts, t.size]
    pieces = [(a, b) for a, b in itertools.pairwise(bounds) if b - a >= 64]
    # every piece projected (in float32) first, then the axes released
    u = (unit * G_M_S2).astype(np.float32)
    vert = []
    for a, b in pieces:
        v = np.empty(b - a, np.float32)
        for i in range(a, b, blk):
            j = min(b, i + blk)
            v[i - a:j - a] = cols[0][i:j] * u[0] + cols[1][i:j] * u[1] + cols[2][i:j] * u[2]
        vert.append(v)
    del cols
    dose: NDArray[np.float64] | None = None  # aw⁴ dt of each sample, then its running sum
    record_s = 0.0
    for a, b in pieces:
        span_s = (int(t[b - 1]) - int(t[a])) * 1e-9
        fs = (b - a - 1) / span_s
        v = vert.pop(0)
        v -= v.mean(dtype=np.float64)
        w = iso2631.wk_weight(v, fs)  # (in float64 blocks)
        del v
        np.power(w, 4, out=w)
        w /= fs
        if (a, b) == (0, t.size):
            dose = w  # one piece, the usual case: no second record-sized array
        else:
            dose = np.zeros(t.size) if dose is None else dose
            dose[a:b] = w
        del w
        record_s += span_s + 1.0 / fs
    dose = np.zeros(t.size) if dose is None else dose
    np.cumsum(dose, out=dose)
    t0 = int(t[0])

    def upto(at_ns: ArrayLike) -> NDArray[np.float64]:
        """The running dose (VDV⁴) up to each time."""
        i = np.searchsorted(t, at_ns, "right")
        return np.where(i > 0, dose[np.maximum(i - 1, 0)], 0.0)

    def part(lo_ns: int, hi_ns: int) -> float:
        lo = np.searchsorted(t, lo_ns, "left")
        return float(upto(hi_ns) - (dose[lo - 1] if lo > 0 else 0.0))

    def s_of(x: int | None) -> float:
        return (x - t0) * 1e-9 if x is not None else float("nan")

    holds4 = completed4 = 0.0
    attempts = []
    for r in records:
        hold4 = float("nan")
        if r.hold_start_ns is not None:
            hold_end = r.hold_end_ns if r.hold_end_ns is not None else r.end_ns
            hold4 = part(r.hold_start_ns, hold_end)
            holds4 += hold4
            completed4 += hold4 if r.status == Outcome.COMPLETED else 0.0
        attempts.append(AttemptDose(
            str(r.trial_id), int(r.attempt), str(r.posture or ""),
            float(r.frequency_hz or float("nan")), str(r.status), s_of(r.start_ns),
            s_of(r.hold_start_ns), s_of(r.hold_end_ns if r.hold_end_ns is not None
                                        else (r.end_ns if r.hold_start_ns is not None
                                              else None)),
            s_of(r.end_ns), part(r.start_ns, r.end_ns) ** 0.25, hold4**0.25))
    total4 = float(dose[-1]) if dose.size else 0.0
    full_s = (int(t[-1]) - t0) * 1e-9 if t.size > 1 else 0.0
    grid = np.arange(0.0, full_s + 1.0, 1.0)
    return SessionExposure(total=total4**0.25, holds=holds4**0.25,
                           holds_completed=completed4**0.25,
                           outside_holds=max(total4 - holds4, 0.0) ** 0.25, record_s=record_s,
                           gaps_s=max(full_s - record_s, 0.0), attempts=tuple(attempts),
                           t0_ns=t0, curve_t_s=grid, curve_vdv=upto(t0 + grid * 1e9) ** 0.25)


def guard_readings(events: Iterable[Any], metadata: dict[str, dict[str, str]]) -> tuple[float,
                                                                                      float]:
    """``(guard, carried)``: the live guard's highest total in the file's ``exposure`` events
    (NaN without any) and the dose a resumed session carried over (m/s^1.75). The guard's total
    only grows, so its highest reading is its last, whatever order a resumed file's copied
    trials put the events in."""
    _, totals = guard_series(events)
    try:
        carried = float(metadata.get("session", {}).get("exposure_carried_vdv_m_s175", 0.0))
    except ValueError:
        carried = 0.0
    return (float(totals.max()) if totals.size else float("nan")), carried


def guard_series(events: Iterable[Any]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Times (ns) and totals (m/s^1.75) of the live guard's readings, in time order."""
    pairs = sorted((int(e.t_ns), float(e.extra["vdv_total_m_s175"])) for e in events
                   if e.kind == EventKind.EXPOSURE and "vdv_total_m_s175" in e.extra)
    return (np.array([p[0] for p in pairs], np.int64),
            np.array([p[1] for p in pairs], np.float64))


def merge_exposure(parts: list[SessionExposure | None]) -> SessionExposure | None:
    """The dose of several sessions of one subject, in recording order: VDVs add by fourth
    powers. The guard's figure adds what each run counted itself (a resumed run's reading less
    what it carried over), so a resumed file beside the one it came from counts once."""
    ex = [e for e in parts if e is not None]
    if len(ex) <= 1:
        return ex[0] if ex else None

    def add(values: Iterable[float]) -> float:
        return float(sum(v**4 for v in values) ** 0.25)

    guards = [e.guard**4 - e.carried**4 for e in ex]
    return SessionExposure(
        total=add(e.total for e in ex), holds=add(e.holds for e in ex),
        holds_completed=add(e.holds_completed for e in ex),
        outside_holds=add(e.outside_holds for e in ex), record_s=sum(e.record_s for e in ex),
        gaps_s=sum(e.gaps_s for e in ex), attempts=tuple(a for e in ex for a in e.attempts),
        guard=float((sum(guards) + ex[0].carried**4) ** 0.25), carried=ex[0].carried)
