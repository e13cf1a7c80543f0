"""Trials out of a session: the steady window of each trial, its estimates and quality flags,
and the table of the seat's dose per attempt (the dose itself: ``analysis.exposure``).

A session is read through ``daq.session`` only, one placement at a time, keeping just each
trial's steady window projected on the patch's gravity direction, in float32 (so a 3 h
session stays well under 2 GB: the reader's table of one placement is most of it). The seat's
whole record is weighted (ISO 2631-1 Wk) while its table is loaded, for the session's dose.

``head`` is the study's: the mean of the forehead's and the back of the head's STHT, for every
estimator (the mean of the two ratios, not the ratio of the averaged signals).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from analysis.exposure import (
    SessionExposure,
    guard_readings,
    guard_series,
    merge_exposure,
    seat_dose,
)
from daq.dsp import estimators, iso2631
from daq.dsp.signals import G_M_S2, drive_frequency, lockin_complexes, vertical_acceleration
from daq.events import Outcome, TrialRecord
from daq.stream import HEAD_PLACEMENTS

if TYPE_CHECKING:  # pandas only for the tables (not in the helper's or a worker's analysis)
    import pandas as pd

    from analysis.split import Helper
    from daq.session.contents import Damage

#: Where STHT is reported: each head sensor, and ``head``, the mean of their two STHTs.
LOCATIONS: tuple[str, ...] = (*HEAD_PLACEMENTS, "head")


#: Every estimator in ``TrialResult.stht`` (``rms_ratio`` is a cross-check, in trials.csv only).
STHT_ESTIMATORS = (*estimators.ESTIMATORS, "rms_ratio")


REQUIRED = ("forehead", "backhead", "seat")


AXES = ("ax", "ay", "az")  #: the columns the analysis reads (g)


#: Tolerances of the quality flags.
FREQ_TOL_HZ = 0.05


FREQ_TOL_REL = 0.02


COHERENCE_MIN = 0.9


SATURATION_G = 15.5  # the ±16 g full scale, less a margin for the top count


SEAT_PLATE_TOL = 0.10  # relative amplitude, and 0.2 rad phase


MOVEMENT_RATIO = 2.5  # max / median of the 1 s running r.m.s. of the non-harmonic residual


DROP_GAP = 2.5  # a gap longer than this many sample periods is a drop


#: Flags that make a trial unusable for the curves (the others are reported only). A trial
#: whose samples disagree with its own plan (drive frequency off, drops in the steady window)
#: never enters curves or statistics.
EXCLUDING = frozenset({"saturation", "missing_sensor", "too_short", "frequency_off", "drops"})


@dataclass
class Window:
    """One placement's samples inside a trial's steady window, already projected."""

    t_ns: NDArray[np.int64]
    a_vert_m_s2: NDArray[np.float32]  #: vertical acceleration, gravity removed
    saturated: bool = False  #: an axis reached the full scale

    @classmethod
    def of(cls, t_ns: NDArray[np.int64], ax: ArrayLike, ay: ArrayLike,
           az: ArrayLike) -> Window:
        """Window from raw axes in g (projected on their own mean gravity direction)."""
        sat = any(float(np.max(np.abs(np.asarray(c)))) > SATURATION_G for c in (ax, ay, az))
        if len(t_ns) < 2:
            return cls(np.asarray(t_ns, np.int64), np.zeros(len(t_ns), np.float32), sat)
        a, _ = vertical_acceleration(ax, ay, az)
        return cls(np.asarray(t_ns, np.int64), a.astype(np.float32), sat)


@dataclass
class TrialResult:
    """Everything measured on one trial. STHTs are dimensionless; phases in rad."""

    trial_id: str
    posture: str
    frequency_hz: float  #: scheduled
    repeat: int
    status: str
    reason: str = ""
    f_plate_hz: float = float("nan")
    f_seat_hz: float = float("nan")
    window_s: float = float("nan")
    fs_hz: float = float("nan")
    seat_amp_m_s2: float = float("nan")
    seat_plate_ratio: float = float("nan")
    seat_plate_phase_rad: float = float("nan")
    seat_aw_rms_m_s2: float = float("nan")  #: steady state over the steady window
    seat_vdv: float = float("nan")  #: m/s^1.75, over the steady window
    seat_crest: float = float("nan")
    stht: dict[str, float] = field(default_factory=dict)  #: "estimator/location" -> value
    phase_rad: dict[str, float] = field(default_factory=dict)  #: lockin, per head sensor
    coherence: dict[str, float] = field(default_factory=dict)  #: h1, per head sensor
    flags: list[str] = field(default_factory=list)

    @property
    def usable(self) -> bool:
        """Completed and free of flags that make its numbers meaningless."""
        return self.status == Outcome.COMPLETED and not (EXCLUDING & set(self.flags))

    def row(self) -> dict[str, Any]:
        """One flat row for ``trials.csv``."""
        d = asdict(self)
        for key in ("stht", "phase_rad", "coherence", "flags"):
            d.pop(key)
        for k, v in self.stht.items():
            d["stht_" + k.replace("/", "_")] = v
        for k, v in self.phase_rad.items():
            d[f"phase_rad_{k}"] = v
        for k, v in self.coherence.items():
            d[f"coherence_{k}"] = v
        d["flags"] = ";".join(self.flags)
        d["usable"] = self.usable
        return d


def trials_frame(results: Iterable[TrialResult]) -> pd.DataFrame:
    """The per-trial table (one row per trial, completed or not)."""
    import pandas as pd

    return pd.DataFrame([r.row() for r in results])


def _drops(t_ns: NDArray[np.int64]) -> int:
    dt = np.diff(t_ns)
    if dt.size == 0:
        return 0
    med = float(np.median(dt))
    return int(np.sum(dt > DROP_GAP * med))


def analyze_trial(meta: dict[str, Any], windows: dict[str, Window]) -> TrialResult:
    """Analyse one completed trial from its placements' steady-window samples.

    ``meta`` carries trial_id, posture, frequency_hz, repeat, status, reason. Signals are
    projected on each patch's own gravity direction, trimmed to whole drive cycles and
    interpolated onto the seat's time base. Every estimator runs on each head sensor; ``head``
    is the mean of the two sensors' values. The seat's exposure figures are its steady state
    over the window (``iso2631.steady_weight``).
    """
    res = TrialResult(**meta)
    missing = [p for p in REQUIRED if p not in windows or windows[p].t_ns.size < 64]
    if missing:
        res.flags.append("missing_sensor")
        note = "no data from " + ", ".join(missing)
        res.reason = f"{res.reason}; {note}" if res.reason else note
        return res
    t0 = int(windows["seat"].t_ns[0])
    vert: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
    for p, w in windows.items():
        if w.t_ns.size < 64:
            continue
        if w.saturated and "saturation" not in res.flags:
            res.flags.append("saturation")
        if _drops(w.t_ns) and "drops" not in res.flags:
            res.flags.append("drops")
        vert[p] = ((w.t_ns - t0).astype(np.float64) * 1e-9, w.a_vert_m_s2.astype(np.float64))
    t_seat, seat = vert["seat"]
    fs = 1.0 / float(np.median(np.diff(t_seat)))
    res.fs_hz = fs
    res.f_seat_hz = drive_frequency(seat, fs)
    f = res.f_seat_hz
    if "plate" in vert:
        tp, plate = vert["plate"]
        res.f_plate_hz = drive_frequency(plate, 1.0 / float(np.median(np.diff(tp))))
        f = res.f_plate_hz
    if abs(f - res.frequency_hz) > max(FREQ_TOL_HZ, FREQ_TOL_REL * res.frequency_hz):
        res.flags.append("frequency_off")
    # Only where every sensor has samples (np.interp would hold the edge value outside), and
    # whole cycles of the measured drive, so the fits and the rms see no partial cycle.
    t_lo = max(float(tt[0]) for tt, _ in vert.values())
    t_hi = min(float(tt[-1]) for tt, _ in vert.values())
    span = np.floor((t_hi - t_lo) * f) / f
    if span * f < 3:
        res.flags.append("too_short")
        return res
    keep = (t_seat >= t_lo) & (t_seat <= t_lo + span)
    t, seat = t_seat[keep], seat[keep]
    res.window_s = float(t[-1] - t[0])
    on_grid = {p: np.interp(t, tt, a) for p, (tt, a) in vert.items() if p != "seat"}
    # every placement's lock-in on the one time base (the sines made once)
    z_of = dict(zip(["seat", *on_grid], lockin_complexes([seat, *on_grid.values()], t, f),
                    strict=True))
    zs = z_of["seat"]
    res.seat_amp_m_s2 = abs(zs)
    for loc in HEAD_PLACEMENTS:
        y = on_grid[loc]
        res.stht[f"peak_ratio/{loc}"] = estimators.peak_ratio(y, seat)
        z = z_of[loc] / zs
        res.stht[f"lockin/{loc}"] = abs(z)
        res.phase_rad[loc] = float(np.angle(z))
        est = estimators.h1(seat, y, fs, f)
        res.stht[f"h1/{loc}"] = abs(est.h)
        res.coherence[loc] = est.coherence
        res.stht[f"rms_ratio/{loc}"] = estimators.rms_ratio(y, seat)
    resid = estimators.harmonic_residual(np.stack([on_grid[p] for p in HEAD_PLACEMENTS]), t, f)
    moved = False
    for r_loc in resid:  # a burst in either head sensor
        rr = iso2631.running_rms(r_loc, fs)
        moved |= bool(rr.size > 2 and rr.max() > MOVEMENT_RATIO
                      * max(float(np.median(rr)), 1e-4 * G_M_S2))
    for est_name in STHT_ESTIMATORS:  # the study's head: the mean of the two sensors' STHT
        res.stht[f"{est_name}/head"] = estimators.head_stht(res.stht[f"{est_name}/forehead"],
                                                            res.stht[f"{est_name}/backhead"])
    if min(res.coherence.values()) < COHERENCE_MIN:
        res.flags.append("low_coherence")
    if moved:
        res.flags.append("movement_artefact")
    if "plate" in on_grid:
        zp = z_of["plate"]
        r = zs / zp if abs(zp) > 0 else complex("nan")
        res.seat_plate_ratio, res.seat_plate_phase_rad = abs(r), float(np.angle(r))
        if not (abs(abs(r) - 1) <= SEAT_PLATE_TOL and abs(np.angle(r)) <= 0.2):
            res.flags.append("seat_not_following")
    aw, fs_aw = iso2631.steady_weight(seat, fs, f)
    res.seat_aw_rms_m_s2 = iso2631.weighted_rms(aw)
    res.seat_vdv = iso2631.vdv(aw, fs_aw)
    res.seat_crest = iso2631.crest_factor(aw)
    return res


class AnalysisError(Exception):
    """Nothing in the session can be analysed (the message says why, for the operator)."""


@dataclass
class SessionAnalysis:
    """Per-trial results of one session (or of several merged sessions of one subject)."""

    sources: list[str]
    subject: str
    protocol: str
    metadata: dict[str, dict[str, str]]
    trials: list[TrialResult]
    truncated: bool = False
    warnings: list[str] = field(default_factory=list)
    #: per placement: configured_hz, delivered_hz, samples, lost_samples (by the sensor's
    #: link), lost_pct, damaged_samples (recorded, in parts of the file that cannot be read)
    sensors: list[dict[str, Any]] = field(default_factory=list)
    #: the hold settings recorded with the trials: hold_s, settle_s, amplitude_mm
    settings: dict[str, Any] = field(default_factory=dict)
    #: the seat's dose over the whole session (None without seat samples)
    exposure: SessionExposure | None = None

    def trials_frame(self) -> pd.DataFrame:
        """The per-trial table."""
        return trials_frame(self.trials)

    def usable(self) -> list[TrialResult]:
        """Completed trials whose numbers are meaningful."""
        return [r for r in self.trials if r.usable]

    def postures(self) -> list[str]:
        """Postures with at least one usable trial, a0 first."""
        return sorted({r.posture for r in self.usable()})

    def curves(self) -> pd.DataFrame:
        """Mean, SD and n of the repeats per posture, frequency, estimator and location.

        Columns: posture, frequency_hz, estimator, location, stht_mean, stht_sd, n.
        """
        import pandas as pd

        rows = []
        for r in self.usable():
            for key, v in r.stht.items():
                est, loc = key.split("/")
                rows.append((r.posture, r.frequency_hz, est, loc, v))
        cols = ["posture", "frequency_hz", "estimator", "location"]
        if not rows:
            return pd.DataFrame(columns=[*cols, "stht_mean", "stht_sd", "n"])
        df = pd.DataFrame(rows, columns=[*cols, "stht"])
        g = df.groupby(cols, sort=True)["stht"]
        out = g.agg(stht_mean="mean", stht_sd="std", n="count").reset_index()
        out["stht_sd"] = out["stht_sd"].fillna(0.0)
        return out

    def peaks(self) -> pd.DataFrame:
        """Peak of each mean curve, its frequency, a band-edge flag and the reduction vs a0 (%)."""
        return peaks_of(self.curves())

    def peak_ratio_bias(self) -> pd.DataFrame:
        """``peak_ratio / lockin - 1`` per frequency and location over usable trials (mean, SD)."""
        import pandas as pd

        rows = []
        for r in self.usable():
            for loc in LOCATIONS:
                pr, li = r.stht.get(f"peak_ratio/{loc}"), r.stht.get(f"lockin/{loc}")
                if pr is not None and li:
                    rows.append((r.frequency_hz, loc, pr / li - 1.0))
        df = pd.DataFrame(rows, columns=["frequency_hz", "location", "bias"])
        if df.empty:
            return pd.DataFrame(columns=["frequency_hz", "location", "bias_mean", "bias_sd", "n"])
        return (df.groupby(["frequency_hz", "location"])["bias"]
                .agg(bias_mean="mean", bias_sd="std", n="count").reset_index())


def peaks_of(curves: pd.DataFrame) -> pd.DataFrame:
    """Peaks of ``curves`` (as from ``SessionAnalysis.curves``).

    Columns: posture, estimator, location, peak, resonance_hz, at_band_edge,
    reduction_vs_a0_pct (``100·(peak_a0 − peak)/peak_a0``; NaN without a0).
    """
    import pandas as pd

    rows = []
    for (post, est, loc), g in curves.groupby(["posture", "estimator", "location"], sort=True):
        g = g.sort_values("frequency_hz")
        i = int(np.argmax(g["stht_mean"].to_numpy()))
        f = g["frequency_hz"].to_numpy()
        rows.append({"posture": post, "estimator": est, "location": loc,
                     "peak": float(g["stht_mean"].iloc[i]), "resonance_hz": float(f[i]),
                     "at_band_edge": bool(i in (0, len(f) - 1))})
    df = pd.DataFrame(rows, columns=["posture", "estimator", "location", "peak",
                                     "resonance_hz", "at_band_edge"])
    ref = df[df["posture"] == "a0"].set_index(["estimator", "location"])["peak"]
    df["reduction_vs_a0_pct"] = [
        100.0 * (ref[(e, lo)] - p) / ref[(e, lo)] if (e, lo) in ref.index else float("nan")
        for e, lo, p in zip(df["estimator"], df["location"], df["peak"], strict=True)
    ]
    return df


def _records_meta(rec: Any) -> dict[str, Any]:
    return {"trial_id": str(rec.trial_id), "posture": str(rec.posture),
            "frequency_hz": float(rec.frequency_hz), "repeat": int(rec.repeat or 0),
            "status": str(rec.status), "reason": str(rec.reason or "")}


def extract_windows(session: Any, records: list[Any], *, dose_records: list[Any] | None = None,
                    seat: str = "seat") -> tuple[list[dict[str, Window]],
                                                 SessionExposure | None]:
    """Steady-window vertical acceleration of each record, per placement, in record order, and
    the seat's dose over the session split by ``dose_records`` (every attempt; None: no dose).

    One placement at a time, only the batches of the steady windows are read (with a dose to
    work out, the seat's whole record); only the projected windows are kept, and the table is
    released before the next placement is read.
    """
    exposure = None
    starts = np.array([r.hold_start_ns for r in records], np.int64)
    ends = np.array([r.hold_end_ns for r in records], np.int64)
    spans = list(zip(starts.tolist(), ends.tolist(), strict=True))
    found: dict[str, dict[int, Window]] = {}
    # The seat first: its whole record and the dose's work arrays, the largest of the run,
    # are then held while no other placement's windows are (the run's peak memory).
    for p in sorted(session.placements, key=lambda p: p != seat):
        whole = p == seat and dose_records is not None  # the dose needs all of its record
        tab = session.samples(p, spans=None if whole else spans, columns=AXES)
        cols = tab.columns
        if not all(c in cols for c in AXES):
            continue
        t = np.asarray(tab.t_ns)
        i0 = np.searchsorted(t, starts, "left")
        i1 = np.searchsorted(t, ends, "right")
        found[p] = {k: Window.of(t[a:b].copy(), cols["ax"][a:b], cols["ay"][a:b],
                                 cols["az"][a:b])
                    for k, (a, b) in enumerate(zip(i0.tolist(), i1.tolist(), strict=True))
                    if b > a}
        # the axes handed over in a list, so that the dose releases them once projected
        axes: list[Any] = [cols.pop(c) for c in AXES]
        del tab, cols
        if whole and dose_records is not None and t.size >= 64:
            exposure = seat_dose(t, axes, dose_records)
        del t, axes
    # each trial's windows in the file's order of placements, as the flags are raised
    out = [{p: found[p][k] for p in session.placements if k in found.get(p, {})}
           for k in range(len(records))]
    return out, exposure


#: Trials analysed per pass by ``trial_results``: their windows are all that is held.
TRIALS_PER_PASS = 10


def trial_results(session: Any, records: list[Any]) -> tuple[list[TrialResult], list[Damage]]:
    """``analyze_trial`` of each completed record (in order), reading their windows (the
    seat's too) a few trials at a time, so that memory stays small whatever their number:
    the share of the trials a helper process analyses (``analysis.split``). With them, the
    file's damaged parts as ``session`` knows them after the reading (a helper's copy of the
    session may find a chunk that changed since the file was opened; this process's does not
    see it)."""
    from analysis.split import trim_heap

    out: list[TrialResult] = []
    for i in range(0, len(records), TRIALS_PER_PASS):
        part = records[i:i + TRIALS_PER_PASS]
        found, _ = extract_windows(session, part)
        out += [analyze_trial(_records_meta(r), w) for r, w in zip(part, found, strict=True)]
        del found
        trim_heap()
    return out, list(session.damages)


def damage_warning(session: Any) -> str:
    """What a damaged file means for its analysis, in one line (``daq info`` lists it all)."""
    n = len(session.damages)
    return (f"the session file is damaged: {n} part{'s' if n > 1 else ''} could not be read "
            f"({session.damaged_parts(session.start_ns or 0, most=2)}); a trial whose steady "
            "window lost samples there is listed as invalid, every other trial is analysed as "
            "recorded (`daq info FILE` lists what was lost, `daq recover FILE --out FIXED` "
            "writes a clean copy)")


def subject_of(metadata: dict[str, dict[str, str]], fallback: str) -> str:
    """The subject id of a session's metadata (``fallback`` when absent)."""
    sub = metadata.get("subject", {})
    return str(sub.get("id") or sub.get("subject") or sub.get("subject_id") or fallback)


def protocol_of(metadata: dict[str, dict[str, str]]) -> str:
    """The protocol's name (or path) recorded in a session's metadata, ``""`` when absent."""
    pro = metadata.get("protocol", {})
    return str(pro.get("name") or pro.get("id") or pro.get("path") or "")


#: The share of the completed trials a helper process analyses (``analyze_session``): this
#: process reads the seat's whole record and works out its dose meanwhile, so it takes fewer.
HELPER_SHARE = 0.7


def analyze_session(path: str, helper: Helper | None = None) -> SessionAnalysis:
    """Read a session file through ``daq.session`` and analyse every trial in it.

    With a ``helper`` (``analysis.split``; None: all in this process), a helper process
    forked once the file is open analyses ``HELPER_SHARE`` of the trials (the first ones)
    while this one works out the seat's dose and analyses the rest: the same numbers.
    Raises ``AnalysisError`` (clear message) for files that cannot be analysed at all.
    """
    from daq.session import SessionFileError, open_session

    try:
        session = open_session(path)
    except SessionFileError as exc:
        raise AnalysisError(str(exc)) from None
    except FileNotFoundError:
        raise AnalysisError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise AnalysisError(f"{path}: is a directory, not a session file") from None
    metadata = {k: dict(v) for k, v in session.metadata.items()}
    warnings: list[str] = []
    if session.truncated:
        warnings.append("the session file is truncated (recording interrupted): "
                        "analysing the trials that are complete in it")
    records = list(session.trials())
    if not records:
        raise AnalysisError(f"{path}: the session has no trials to analyse")
    missing = [p for p in REQUIRED if p not in session.placements]
    if missing:
        warnings.append(f"no data from sensor(s) {', '.join(missing)}")
    if "plate" not in session.placements:
        warnings.append("no plate sensor: drive frequency measured on the seat, "
                        "seat/plate agreement not checked")
    done = [r for r in records if r.status == Outcome.COMPLETED and r.hold_start_ns is not None
            and r.hold_end_ns is not None]
    k = round(HELPER_SHARE * len(done)) if helper is not None and len(done) > 1 else 0
    if k and helper is not None and not helper.start(f"analysing the trials of {path}",
                                                     trial_results, session, done[:k]):
        k = 0
    found, exposure = extract_windows(session, done[k:], dose_records=records)
    analysed = [analyze_trial(_records_meta(r), w) for r, w in zip(done[k:], found,
                                                                   strict=True)]
    del found
    if k and helper is not None:
        theirs, damages = helper.result()
        analysed = theirs + analysed
        session.damages += [d for d in damages if d not in session.damages]
    if session.damages:
        warnings.append(damage_warning(session))
    results_of = iter(analysed)
    results = [next(results_of) if rec.status == Outcome.COMPLETED
               and rec.hold_start_ns is not None and rec.hold_end_ns is not None
               else TrialResult(**_records_meta(rec)) for rec in records]
    an = SessionAnalysis(sources=[str(path)], subject=subject_of(metadata, "unknown"),
                         protocol=protocol_of(metadata), metadata=metadata, trials=results,
                         truncated=bool(session.truncated), warnings=warnings,
                         sensors=sensor_table(session, metadata),
                         settings=hold_settings(records), exposure=exposure)
    if exposure is not None:
        guard, carried = guard_readings(session.events, metadata)
        g_t, g_v = guard_series(session.events)
        an.exposure = replace(exposure, guard=guard, carried=carried, guard_vdv=g_v,
                              guard_t_s=(g_t - exposure.t0_ns).astype(np.float64) * 1e-9)
    if not an.usable():
        raise AnalysisError(f"{path}: no completed trial could be analysed"
                            + (f" ({'; '.join(warnings)})" if warnings else ""))
    return an


def sensor_table(session: Any, metadata: dict[str, dict[str, str]]) -> list[dict[str, Any]]:
    """Configured and delivered rate (Hz) and lost samples of each placement."""
    rig = metadata.get("rig", {})
    rows = []
    for p in session.placements:
        st = session.sensor_stats.get(p)
        if st is None:
            continue
        try:
            conf = float(rig.get(f"{p}.configured_hz", "nan"))
        except ValueError:
            conf = float("nan")
        expected = st.samples + st.lost_samples
        rows.append({"placement": p, "configured_hz": conf, "delivered_hz": st.delivered_hz,
                     "samples": st.samples, "lost_samples": st.lost_samples,
                     "lost_pct": 100.0 * st.lost_samples / expected if expected else 0.0,
                     "damaged_samples": st.damaged_samples})
    return rows


def hold_settings(records: list[TrialRecord]) -> dict[str, Any]:
    """Hold, settle and amplitude settings recorded with the first completed trial."""
    for r in records:
        extra = r.extra
        if r.status == Outcome.COMPLETED and extra:
            return {k: extra[k] for k in ("hold_s", "settle_s", "amplitude_mm") if k in extra}
    return {}


def merge(analyses: list[SessionAnalysis]) -> SessionAnalysis:
    """Merge sessions of one subject (a resumed or split session): later trials win."""
    by_id: dict[str, TrialResult] = {}
    for a in analyses:
        for r in a.trials:
            if r.trial_id not in by_id or r.status == Outcome.COMPLETED:
                by_id[r.trial_id] = r
    first = analyses[0]
    return SessionAnalysis(sources=[s for a in analyses for s in a.sources],
                           subject=first.subject, protocol=first.protocol,
                           metadata=first.metadata, trials=list(by_id.values()),
                           truncated=any(a.truncated for a in analyses),
                           warnings=[w for a in analyses for w in a.warnings],
                           sensors=[s for a in analyses for s in a.sensors],
                           settings=first.settings,
                           exposure=merge_exposure([a.exposure for a in analyses]))


def exposure_frame(an: SessionAnalysis) -> pd.DataFrame:
    """One row per trial attempt, in recording order: its status, the seat's VDV from prompt to
    trial end and over its hold (m/s^1.75, from the whole seat record), and for analysed trials
    the steady window's Wk r.m.s. (m/s²), VDV and crest factor (its steady state)."""
    import pandas as pd

    ex = an.exposure
    steady = {r.trial_id: r for r in an.usable()}
    rows = []
    for a in ex.attempts if ex is not None else ():
        r = steady.get(a.trial_id) if a.status == "completed" else None
        rows.append({"trial_id": a.trial_id, "attempt": a.attempt, "posture": a.posture,
                     "frequency_hz": a.frequency_hz, "status": a.status,
                     "start_s": a.start_s, "hold_start_s": a.hold_start_s,
                     "hold_end_s": a.hold_end_s, "vdv_attempt": a.vdv_attempt,
                     "vdv_hold": a.vdv_hold,
                     "seat_aw_rms_m_s2": r.seat_aw_rms_m_s2 if r else float("nan"),
                     "seat_vdv": r.seat_vdv if r else float("nan"),
                     "seat_crest": r.seat_crest if r else float("nan")})
    return pd.DataFrame(rows, columns=["trial_id", "attempt", "posture", "frequency_hz",
                                       "status", "start_s", "hold_start_s", "hold_end_s",
                                       "vdv_attempt", "vdv_hold", "seat_aw_rms_m_s2",
                                       "seat_vdv", "seat_crest"])
