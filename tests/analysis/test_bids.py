"""`analyze export-bids`: a Motion-BIDS dataset that the official validator passes with no
error, whose motion data read back equal the session's samples (values, indices, times), and
whose participants.tsv holds no name."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pytest
from typer.testing import CliRunner

from analysis.bids import validate as bv
from analysis.bids.export import CHANNELS, export_dataset
from analysis.cli import app
from daq.session import SessionWriter, open_session
from daq.stream import Event, SampleBatch
from tests.daq.damage import DAMAGES, write_study

SAMPLE = Path(__file__).parents[2] / "sample_data" / "demo_nominal_200hz.mcap"
LOST = range(130, 167)  # seat samples lost in transmission in the synthetic session


def _gap_session(path: Path) -> Path:
    """Two sensors with every channel (acceleration, gyro, angles, temperature) at 400 Hz,
    37 seat samples lost, a subject with the optional facts and a name in the notes."""
    rng = np.random.default_rng(3)
    w = SessionWriter(path, fsync=False)
    w.add_metadata("session", {"session_id": "abc123", "operator": "Jane Operator",
                               "notes": "subject is called John Smith",
                               "start_wall_time": "2026-12-01T10:00:00+00:00"})
    w.add_metadata("subject", {"id": "P-07", "age_years": "31", "mass_kg": "72.5",
                               "height_m": "1.78"})
    w.add_metadata("protocol", {"name": "short", "text": '[postures.a0]\ninstruction = "Sit."'})
    w.add_metadata("rig", {"seat.configured_hz": "400", "forehead.configured_hz": "400"})
    names = ("ax", "ay", "az", "wx", "wy", "wz", "roll", "pitch", "yaw", "temp_c")
    kw = {"trial_id": "a0-2hz-r1", "posture": "a0", "frequency_hz": 2.0, "repeat": 1}
    w(Event(0, "prompt", **kw))
    w(Event(1_000_000, "hold_start", **kw))
    for p in ("forehead", "seat"):
        for first in range(0, 400, 40):
            idx = np.arange(first, first + 40)
            keep = idx if p != "seat" else idx[~np.isin(idx, LOST)]
            if keep.size == 0:
                continue
            t = (keep * 2_500_000 + 1_000_000 + (7 if p == "seat" else 0)).astype(np.int64)
            cols = {c: rng.normal(size=keep.size).astype(np.float32) for c in names}
            cols["temp_c"] = np.full(keep.size, 24.5, np.float32)
            # a batch per run of consecutive indices, as the recorder writes them
            breaks = np.flatnonzero(np.diff(keep) != 1) + 1
            for part, tp in zip(np.split(keep, breaks), np.split(t, breaks), strict=True):
                sel = np.isin(keep, part)
                w(SampleBatch(p, int(part[0]), tp, {c: v[sel] for c, v in cols.items()}))
    w(Event(1_001_000_000, "hold_end", **kw))
    w(Event(1_002_000_000, "trial_end", outcome="completed", **kw))
    w.close()
    return path


def _tsv(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8", newline="") as f:
        return list(csv.DictReader(f, delimiter="\t"))


def _read_motion(base: str) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """(rows present, latency s, {session column: float32 in session units})."""
    chans = _tsv(Path(f"{base}_channels.tsv"))
    names = [c["name"] for c in chans]
    first = Path(f"{base}_motion.tsv").read_text().split("\n", 1)[0].split("\t")
    assert len(first) == len(names)
    assert all(v == "n/a" or float(v) == float(v) for v in first)  # no header row
    t = pacsv.read_csv(f"{base}_motion.tsv",
                       read_options=pacsv.ReadOptions(column_names=names),
                       parse_options=pacsv.ParseOptions(delimiter="\t"),
                       convert_options=pacsv.ConvertOptions(
                           null_values=["n/a"], column_types={n: pa.float64() for n in names}))
    lat = t.column("latency")
    present = np.flatnonzero(lat.is_valid().to_numpy(zero_copy_only=False))
    cols = {}
    for c in chans[1:]:
        col = c["name"].split("_", 1)[1]
        assert (c["type"], c["units"], c["component"]) == (
            CHANNELS[col].type, CHANNELS[col].units, CHANNELS[col].component)
        v = t.column(c["name"]).to_numpy(zero_copy_only=False)[present]
        cols[col] = (v / CHANNELS[col].to_bids).astype(np.float32)
    return present, lat.to_numpy(zero_copy_only=False)[present], cols


def _round_trip(root: Path, src: Path, sub: str) -> None:
    s = open_session(src)
    task = s.metadata["protocol"]["name"]
    for p in s.placements:
        table = s.samples(p)
        base = str(root / f"sub-{sub}" / "ses-1" / "motion" / f"sub-{sub}_ses-1_task-{task}"
                   f"_tracksys-{p}")
        present, lat, cols = _read_motion(base)
        np.testing.assert_array_equal(present, table.index - table.index[0])
        assert set(cols) == set(table.columns)
        for c, v in cols.items():
            np.testing.assert_array_equal(v, table.columns[c], err_msg=f"{p} {c}")
        assert np.max(np.abs(lat * 1e9 - (table.t_ns - table.t_ns[0]))) <= 500.5
        events = _tsv(Path(f"{base}_events.tsv"))
        trials = s.trials()
        assert [e["trial_id"] for e in events] == [t.trial_id for t in trials]
        for e, tr in zip(events, trials, strict=True):
            assert abs(round(float(e["onset"]) * 1e9) + int(table.t_ns[0]) - tr.start_ns) <= 500
            assert (e["trial_type"], e["status"]) == (tr.posture, tr.status)


@pytest.fixture(scope="module")
def export(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("bids")
    gap = _gap_session(d / "gap.mcap")
    out = d / "dataset"
    res = CliRunner().invoke(app, ["export-bids", str(SAMPLE), str(gap), "--out", str(out),
                                   "--author", "Doe, Jane", "--author", "Roe, Richard",
                                   "--institution", "Example University", "--no-validate"])
    assert res.exit_code == 0, res.output
    assert "2 subject(s), 2 session(s)" in res.output
    assert "warning" not in res.output  # intact files: their motion files are the recording
    return out, gap


def test_a_damaged_session_is_exported_with_a_warning_of_its_n_a_rows(tmp_path: Path) -> None:
    study = write_study(tmp_path / "study.mcap")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(DAMAGES["samples-chunk-50"](study, study.read_bytes()).data)
    s = open_session(bad)
    (placement, stats), = [(p, st) for p, st in s.sensor_stats.items() if st.damaged_samples]
    result = export_dataset([bad], tmp_path / "dataset")
    assert len(result.warnings) == 1
    assert "1 part of it could not be read" in result.warnings[0]
    assert f"{placement}: {stats.damaged_samples}" in result.warnings[0]
    motion = next((tmp_path / "dataset").rglob(f"*tracksys-{placement}_motion.tsv"))
    rows = motion.read_text().splitlines()
    assert sum(r.startswith("n/a") for r in rows) == stats.damaged_samples
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(DAMAGES["cut-50"](study, study.read_bytes()).data)
    (said,) = export_dataset([cut], tmp_path / "cut-dataset").warnings
    assert "cut short" in said


def test_official_validator_finds_no_error(export: tuple[Path, Path], tmp_path: Path) -> None:
    out, _ = export
    v = bv.validate(out, cache_dir=tmp_path / "deno")
    print("validator warnings:", *sorted({i["code"] for i in v.warnings}))
    assert v.version, "the validator ran and reported its schema"
    assert not v.errors, [v.describe(i) for i in v.errors]
    # the check can fail: a lower-case channel type is an error to this validator
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    ch = next(bad.rglob("*tracksys-seat_channels.tsv"))
    ch.write_text(ch.read_text().replace("\tACCEL\t", "\taccel\t"))
    assert any(i["code"] == "TSV_VALUE_INCORRECT_TYPE" for i in bv.validate(
        bad, cache_dir=tmp_path / "deno").errors)


def test_motion_data_read_back_equal_the_samples(export: tuple[Path, Path]) -> None:
    out, gap = export
    _round_trip(out, SAMPLE, "NOMINAL")
    _round_trip(out, gap, "P07")
    base = out / "sub-P07" / "ses-1" / "motion" / "sub-P07_ses-1_task-short_tracksys-seat"
    rows = Path(f"{base}_motion.tsv").read_text().splitlines()
    assert [i for i, r in enumerate(rows) if r.startswith("n/a")] == list(LOST)
    side = json.loads(Path(f"{base}_motion.json").read_text())
    assert side["TrackingSystemName"] == "seat"
    assert side["SamplingFrequency"] == 400.0
    assert side["GYROChannelCount"] == 3
    assert side["MotionChannelCount"] == 11
    assert side["SubjectArtefactDescription"].startswith("37 samples lost")


def test_participants_hold_pseudonymous_ids_and_facts_never_a_name(
        export: tuple[Path, Path]) -> None:
    out, _ = export
    rows = _tsv(out / "participants.tsv")
    assert rows == [
        {"participant_id": "sub-NOMINAL", "age": "n/a", "mass_kg": "n/a", "height_m": "n/a",
         "simulated": "yes"},
        {"participant_id": "sub-P07", "age": "31", "mass_kg": "72.5", "height_m": "1.78",
         "simulated": "no"}]
    text = "".join(p.read_text() for p in out.rglob("*") if p.suffix in (".tsv", ".json",
                                                                        ".md")
                   and "motion.tsv" not in p.name)
    for name in ("Jane Operator", "John Smith"):
        assert name not in text
    assert "Simulated data" in (out / "README.md").read_text()
    assert _tsv(out / "sub-P07" / "sub-P07_sessions.tsv")[0]["wbv_session_id"] == "abc123"


def test_pseudonymize_writes_the_key_outside(tmp_path: Path, export: tuple[Path, Path]) -> None:
    _, gap = export
    out = tmp_path / "ds"
    res = CliRunner().invoke(app, ["export-bids", str(gap), "--out", str(out),
                                   "--pseudonymize", "--no-validate"])
    assert res.exit_code == 0, res.output
    assert (out / "sub-01").is_dir()
    key = tmp_path / "ds-pseudonym-key.tsv"
    assert key.read_text() == "subject_id\tparticipant_id\nP-07\tsub-01\n"
    assert "P-07" not in (out / "participants.tsv").read_text()
    res = CliRunner().invoke(app, ["export-bids", str(gap), "--out", str(out), "--no-validate"])
    assert res.exit_code == 2
    assert "not empty" in res.output


def test_an_export_that_would_not_fit_is_refused_before_writing(
        tmp_path: Path, export: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil as sh

    _, gap = export
    real = sh.disk_usage
    monkeypatch.setattr(sh, "disk_usage", lambda p: real(p)._replace(free=1000))
    out = tmp_path / "new" / "ds"
    res = CliRunner().invoke(app, ["export-bids", str(gap), "--out", str(out), "--no-validate"])
    assert res.exit_code == 2
    assert "GB free" in res.output
    assert not out.exists()
    assert not out.with_name("ds.partial").exists()
