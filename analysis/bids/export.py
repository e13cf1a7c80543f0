"""Session files -> a Motion-BIDS dataset (the layout is in ``analysis.bids.layout``).

Per session and tracking system: a headerless ``*_motion.tsv`` whose row k is the sensor's
sample k counted from its first (a lost sample is a row of ``n/a``; the first column is the
LATENCY, each sample's time since the sensor's first sample), its ``*_channels.tsv`` and
``.json``, ``*_motion.json`` and ``*_events.tsv`` / ``.json`` (onsets from that system's
first sample). Per subject ``sessions.tsv``, per session ``scans.tsv``; at the top
``dataset_description.json``, ``participants.tsv`` / ``.json`` and ``README.md``.

One placement's samples are in memory at a time. Motion data must be plain TSV (BIDS refuses
``.tsv.gz``): a demo session (10 min, 200 Hz) gives ~24 MB.
"""

from __future__ import annotations

import datetime as dt
import json
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from analysis.bids import layout
from daq.dsp.signals import G_M_S2

CHANNELS = layout.channels(G_M_S2)


def write_json(path: Path, obj: object) -> None:
    """A JSON sidecar, indented."""
    path.write_text(json.dumps(obj, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")


def write_tsv(path: Path, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
    """A TSV with a header row."""
    path.write_text("\n".join("\t".join(r) for r in [list(header), *rows]) + "\n",
                    encoding="utf-8")


def sig9(x: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    """``x`` rounded to 9 significant digits (the nearest double, so that it prints with at
    most 9). The relative error <= 1e-8 is below half a float32 step (>= 2.98e-8), so
    ``float32(value / 9.80665)`` gives back the recorded float32 exactly."""
    ax = np.abs(x)
    k = 8 - np.floor(np.log10(np.where(ax > 0, ax, 1.0))).astype(np.int64)
    p = 10.0 ** np.abs(k)
    return np.where(k >= 0, np.round(x * p) / p, np.round(x / p) * p)


def write_motion_tsv(path: Path, index: np.ndarray[Any, Any], t_ns: np.ndarray[Any, Any],
                     columns: dict[str, np.ndarray[Any, Any]]) -> int:
    """Headerless TSV, one row per sample index from the first to the last (``n/a`` where a
    sample was lost); returns the number of rows."""
    rows = index - index[0]
    n = int(rows[-1]) + 1
    lost = np.ones(n, bool)
    lost[rows] = False

    def spread(values: np.ndarray[Any, Any], dtype: Any) -> pa.Array:
        full = np.zeros(n, dtype)
        full[rows] = values
        return pa.array(full, mask=lost)

    arrays = [spread(np.round((t_ns - t_ns[0]) / 1e9, 6), np.float64)]
    for name, v in columns.items():
        ch = CHANNELS[name]
        arrays.append(spread(sig9(v.astype(np.float64) * ch.to_bids), np.float64)
                      if ch.to_bids != 1.0 else spread(v, np.float32))
    table = pa.Table.from_arrays(arrays, names=[f"c{i}" for i in range(len(arrays))])
    pacsv.write_csv(table, path, pacsv.WriteOptions(
        include_header=False, delimiter="\t", quoting_style="none", null_string="n/a"))
    return n


def iso_utc(t: dt.datetime) -> str:
    """UTC without a suffix, microseconds (BIDS allows at most 6 decimals)."""
    return t.astimezone(dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%f")


def start_wall(meta: dict[str, dict[str, str]]) -> dt.datetime | None:
    """When the session started (wall clock, UTC); None when the file does not say."""
    text = meta.get("session", {}).get("start_wall_time", "")
    try:
        t = dt.datetime.fromisoformat(text)
    except ValueError:
        return None
    return t if t.tzinfo else t.replace(tzinfo=dt.UTC)


def acq_time(meta: dict[str, dict[str, str]], offset_ns: int = 0) -> str:
    """The session's start plus ``offset_ns`` as a BIDS acq_time (``n/a`` when unknown)."""
    start = start_wall(meta)
    return "n/a" if start is None else iso_utc(start + dt.timedelta(microseconds=offset_ns // 1000))


#: BIDS motion TSV bytes per session file byte, measured on demo sessions (185 MB of TSV
#: from a 33 MB file at 1.6 kHz, 24 MB from the 14 MB one at 200 Hz), rounded up.
TSV_PER_FILE_BYTE = 6.0


def check_space(paths: Sequence[Path], out: Path) -> None:
    """Refuse before writing anything when the export would not fit on ``out``'s disk."""
    need = TSV_PER_FILE_BYTE * sum(p.stat().st_size for p in paths if p.is_file())
    probe = out
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    if need > free:
        raise layout.BidsError(f"the export needs about {need / 1e9:.1f} GB (BIDS motion data "
                               f"are plain text) and {probe} has {free / 1e9:.1f} GB free")


@dataclass
class Institution:
    """The recommended institution keys of each motion sidecar (left out when not given)."""

    name: str | None = None
    address: str | None = None
    department: str | None = None

    def keys(self) -> dict[str, str]:
        """The sidecar keys."""
        pairs = (("InstitutionName", self.name), ("InstitutionAddress", self.address),
                 ("InstitutionalDepartmentName", self.department))
        return {k: v for k, v in pairs if v}


def _events(trials: list[Any], t0: int) -> list[list[str]]:
    def rel(t_ns: int | None) -> str:
        return "n/a" if t_ns is None else f"{(t_ns - t0) / 1e9:.6f}"

    rows = []
    for tr in trials:
        hold = tr.hold_start_ns is not None and tr.hold_end_ns is not None
        rows.append([
            rel(tr.start_ns), f"{max(0, tr.end_ns - tr.start_ns) / 1e9:.6f}",
            tr.posture or "n/a", tr.trial_id,
            "n/a" if tr.frequency_hz is None else f"{tr.frequency_hz:g}",
            "n/a" if tr.repeat is None else str(tr.repeat), str(tr.attempt), tr.status,
            tr.reason or "n/a", rel(tr.hold_start_ns) if hold else "n/a",
            f"{(tr.hold_end_ns - tr.hold_start_ns) / 1e9:.6f}" if hold else "n/a"])
    return rows


def export_session(s: Any, root: Path, sub: str, ses: str, task: str,
                   institution: Institution) -> int:
    """Write one session's files under ``root/sub-SUB/ses-SES``; returns the bytes of motion
    data written."""
    meta = s.metadata
    software = meta.get("software", {}).get("version", "n/a")
    ses_dir = root / f"sub-{sub}" / f"ses-{ses}"
    mdir = ses_dir / "motion"
    mdir.mkdir(parents=True, exist_ok=True)
    stem = f"sub-{sub}_ses-{ses}_task-{task}"
    levels = layout.posture_levels(meta.get("protocol", {}).get("text", ""))
    trials = s.trials()
    scans: list[list[str]] = []
    written = 0
    for p in s.placements:
        table = s.samples(p)
        names = [c for c in CHANNELS if c in table.columns]
        if len(table) == 0 or not names:
            continue
        base = f"{stem}_tracksys-{p}"
        n_rows = write_motion_tsv(mdir / f"{base}_motion.tsv", table.index, table.t_ns,
                                  {c: table.columns[c] for c in names})
        written += (mdir / f"{base}_motion.tsv").stat().st_size
        t0, t1 = int(table.t_ns[0]), int(table.t_ns[-1])
        where = layout.PLACEMENT_TEXT.get(p, p)
        chan_rows = [["latency", "n/a", "LATENCY", p, "s", where, "n/a"]]
        chan_rows += [[f"{p}_{c}", CHANNELS[c].component, CHANNELS[c].type, p,
                       CHANNELS[c].units, where, "sensor"] for c in names]
        write_tsv(mdir / f"{base}_channels.tsv", layout.CHANNEL_COLUMNS, chan_rows)
        write_json(mdir / f"{base}_channels.json", layout.CHANNELS_JSON)
        counts = dict.fromkeys(layout.COUNT_TYPES, 0)
        counts["LATENCY"] = 1
        for c in names:
            counts[CHANNELS[c].type] += 1
        try:
            nominal_hz = float(meta.get("rig", {}).get(f"{p}.configured_hz", ""))
        except ValueError:
            nominal_hz = float("nan")
        span_s = (t1 - t0) / 1e9
        effective = (len(table) - 1) / span_s if span_s > 0 else 0.0
        write_json(mdir / f"{base}_motion.json", {
            "TaskName": task,
            "TaskDescription": layout.TASK_DESCRIPTION,
            "Instructions": " | ".join(f"{k}: {v}" for k, v in levels.items()) or "n/a",
            "TrackingSystemName": p,  # = the tracksys label
            "SamplingFrequency": nominal_hz if np.isfinite(nominal_hz) else round(effective, 6),
            "SamplingFrequencyEffective": round(effective, 6),
            "RecordingDuration": round(span_s, 6),
            "MotionChannelCount": 1 + len(names),
            **{f"{k}ChannelCount": v for k, v in counts.items()},
            "TrackedPointsCount": 1,
            "MissingValues": "n/a",
            "SubjectArtefactDescription": f"{n_rows - len(table)} samples lost in "
                                          "transmission (rows of n/a)",
            **institution.keys(),
            "Manufacturer": "WitMotion",
            "ManufacturersModelName": "WT9011G4K",
            "DeviceSerialNumber": meta.get("rig", {}).get(f"{p}.device_id", "n/a"),
            "SoftwareVersions": f"wbv-lab {software}",
        })
        write_tsv(mdir / f"{base}_events.tsv", list(layout.EVENT_COLUMNS), _events(trials, t0))
        write_json(mdir / f"{base}_events.json", layout.events_json(levels, software))
        scans.append([f"motion/{base}_motion.tsv",
                      acq_time(meta, t0)])
        del table
    if not scans:
        raise layout.BidsError(f"{s.path}: no sensor samples to export")
    write_tsv(ses_dir / f"sub-{sub}_ses-{ses}_scans.tsv", ["filename", "acq_time"], scans)
    return written


@dataclass
class Export:
    """What was exported."""

    root: Path
    subjects: dict[str, str] = field(default_factory=dict)  #: session subject id -> BIDS label
    sessions: int = 0
    motion_bytes: int = 0
    #: what a reader of the dataset must know about a session file (damaged, cut short)
    warnings: list[str] = field(default_factory=list)


def session_warning(s: Any) -> str | None:
    """Why a session's motion files are not its whole recording (None: they are)."""
    what = []
    if s.damages:
        n = len(s.damages)
        lost = [f"{p}: {st.damaged_samples}" for p, st in s.sensor_stats.items()
                if st.damaged_samples]
        what.append(f"{n} part{'s' if n > 1 else ''} of it could not be read"
                    + (f" (their samples are rows of n/a in the motion files: "
                       f"{', '.join(lost)})" if lost else ""))
    if s.truncated:
        what.append("it is cut short (the recording was interrupted; exported up to the cut)")
    if not what:
        return None
    return f"{s.path}: {'; '.join(what)}; `daq info` lists what was lost"


def subject_labels(ids: Sequence[str], pseudonymize: bool) -> dict[str, str]:
    """BIDS subject labels: the ids cleaned to letters and digits (refused when two collide),
    or with ``pseudonymize`` ``01``, ``02``, ... in the order of the ids."""
    unique = sorted(set(ids))
    if pseudonymize:
        width = max(2, len(str(len(unique))))
        return {s: f"{i:0{width}d}" for i, s in enumerate(unique, start=1)}
    out: dict[str, str] = {}
    for s in unique:
        lab = layout.label(s, "subject id")
        clash = [k for k, v in out.items() if v == lab]
        if clash:
            raise layout.BidsError(f"subject ids {clash[0]!r} and {s!r} give the same BIDS label "
                                   f"sub-{lab}; use --pseudonymize")
        out[s] = lab
    return out


def export_dataset(paths: Sequence[Path], out: Path, *, authors: Sequence[str] = (),
                   institution: Institution | None = None, pseudonymize: bool = False,
                   license_id: str = "CC0") -> Export:
    """Export the session files ``paths`` into the (new, empty) folder ``out``."""
    from daq.session import SessionFileError, open_session

    check_space(paths, out)
    opened = []
    for p in paths:
        try:
            opened.append(open_session(p))
        except (SessionFileError, OSError) as exc:
            raise layout.BidsError(f"{p}: {exc}") from None
    ids = [s.metadata.get("subject", {}).get("id", "unknown") for s in opened]
    labels = subject_labels(ids, pseudonymize)
    result = Export(out, labels)
    out.mkdir(parents=True, exist_ok=True)
    participants: dict[str, list[str]] = {}
    by_subject: dict[str, list[Any]] = {}
    for sid, s in zip(ids, opened, strict=True):
        by_subject.setdefault(sid, []).append(s)
    for sid, group in sorted(by_subject.items()):
        sub = labels[sid]
        group.sort(key=lambda s: (acq_time(s.metadata), s.path))
        rows = []
        for k, s in enumerate(group, start=1):
            meta = s.metadata
            task = layout.label(meta.get("protocol", {}).get("name") or "record", "protocol")
            result.motion_bytes += export_session(s, out, sub, str(k), task,
                                                  institution or Institution())
            if (why := session_warning(s)) is not None:
                result.warnings.append(why)
            rows.append([f"ses-{k}", acq_time(meta),
                         meta.get("session", {}).get("session_id", "n/a")])
            facts = {**meta.get("subject", {})}
            row = participants.setdefault(sub, [f"sub-{sub}", *(
                facts.get(key) or "n/a" for key in layout.PARTICIPANT_FACTS.values()), "no"])
            if "simulation" in meta:
                row[-1] = "yes"
            result.sessions += 1
        write_tsv(out / f"sub-{sub}" / f"sub-{sub}_sessions.tsv",
                  ["session_id", "acq_time", "wbv_session_id"], rows)
        write_json(out / f"sub-{sub}" / f"sub-{sub}_sessions.json", {
            "acq_time": {"Description": "start of the session (UTC)"},
            "wbv_session_id": {"Description": "id of the wbv-lab session file this session "
                                              "was exported from (daq info)"}})
    version = opened[0].metadata.get("software", {}).get("version", "n/a") if opened else "n/a"
    description: dict[str, Any] = {"Name": layout.NAME, "BIDSVersion": layout.BIDS_VERSION,
                                   "DatasetType": "raw", "License": license_id}
    if authors:
        description["Authors"] = list(authors)
    description["GeneratedBy"] = [{"Name": "wbv-lab", "Version": version,
                                   "Description": "analyze export-bids"}]
    write_json(out / "dataset_description.json", description)
    simulated = any(r[-1] == "yes" for r in participants.values())
    (out / "README.md").write_text(layout.readme(simulated), encoding="utf-8")
    write_tsv(out / "participants.tsv", layout.PARTICIPANT_COLUMNS,
              [participants[k] for k in sorted(participants)])
    write_json(out / "participants.json", layout.PARTICIPANTS_JSON)
    return result
