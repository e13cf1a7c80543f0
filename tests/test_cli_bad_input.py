"""Every command x bad input: one line on stderr, exit 2, no traceback (issue 14 section 4).

The commands run in-process through the console scripts' own entry point
(``daq.cli_errors.main``), so what is checked is what an operator sees.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from analysis.cli import app as analyze_app
from daq.cli import app as daq_app
from daq.cli_errors import main
from tests.daq.damage import study_items, write_study

RIGS = {
    "bad-scheme": 'url = "foo://x"',
    "missing-port": 'url = "serial:///dev/ttyNOPE0?baud=921600"',
    "bad-baud": 'url = "serial:///dev/ttyUSB0?baud=fast"',
    "missing-replay": 'url = "replay:///no/such/capture.wit"',
    "negative-rate": 'url = "serial:///dev/ttyUSB0"\nrate_hz = -5',
    "unreachable-ble": 'url = "ble://AA:BB:CC:DD:EE:01"',
}
PROTOCOL = """
[protocol]
name = "short"
frequencies_hz = [3.0]
repeats = 1
hold_s = 2.0
rest_s = 1.0
settle_s = 1.0
amplitude_mm = 3.0
[postures.{posture}]
instruction = "Sit upright."
"""


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    out: dict[str, Path] = {"dir": d}
    out["junk"] = d / "junk.mcap"
    out["junk"].write_text("notes of the session, not the session itself\n")
    out["empty"] = d / "empty.mcap"
    out["empty"].write_bytes(b"")
    out["session"] = write_study(d / "s.mcap", study_items(trials=2))
    out["existing"] = d / "existing.mcap"
    out["existing"].write_bytes(out["session"].read_bytes())
    out["a_file"] = d / "a-file"
    out["a_file"].write_text("x")
    for name, sensor in RIGS.items():
        text = "rate_hz = 1600\n" + "".join(
            f"[sensors.{p}]\n" + (sensor if p == "forehead" else f'url = "sim://{p}"') + "\n"
            for p in ("forehead", "backhead", "seat", "plate"))
        out[name] = d / f"{name}.toml"
        out[name].write_text(text)
    out["missing-placement"] = d / "missing-placement.toml"
    out["missing-placement"].write_text('[sensors.seat]\nurl = "sim://seat"\n')
    out["unknown-placement"] = d / "unknown-placement.toml"
    out["unknown-placement"].write_text('[sensors.knee]\nurl = "sim://seat"\n')
    out["protocol"] = d / "p.toml"
    out["protocol"].write_text(PROTOCOL.format(posture="a0"))
    out["bad-posture"] = d / "bad-posture.toml"
    out["bad-posture"].write_text(PROTOCOL.format(posture="z9"))
    out["curve"] = d / "curve.csv"
    out["curve"].write_text("frequency_hz,magnitude\n1,abc\n")
    return out


def _run(prog: str, args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    with pytest.raises(SystemExit) as done:
        main(daq_app if prog == "daq" else analyze_app, args=args, prog_name=prog)
    err = capsys.readouterr().err
    code = done.value.code
    return int(code) if isinstance(code, int) else 1, err


BAD = [
    # daq info
    ("daq", ["info", "{dir}/missing.mcap"], "no such file"),
    ("daq", ["info", "{dir}"], "is a folder"),
    ("daq", ["info", "{junk}"], "not an MCAP file"),
    ("daq", ["info", "{empty}"], "too short"),
    ("daq", ["info", "{session}", "--format", "xml"], "--format"),
    ("daq", ["info"], "Missing argument"),
    # daq recover
    ("daq", ["recover", "{junk}", "--out", "{dir}/r.mcap"], "not an MCAP file"),
    ("daq", ["recover", "{dir}/missing.mcap", "--out", "{dir}/r.mcap"], "no such file"),
    ("daq", ["recover", "{session}", "--out", "{existing}"], "exists"),
    ("daq", ["recover", "{session}", "--out", "{a_file}/x.mcap"], "cannot create"),
    ("daq", ["recover", "{session}", "--out", "{session}", "--force"], "must not overwrite"),
    # daq record: every kind of bad rig, and the options
    *[("daq", ["record", f"{{{name}}}", "--out", "{dir}/r.mcap", "--duration", "1"], word)
      for name, word in [("bad-scheme", "unknown scheme"), ("missing-port", "ttyNOPE0"),
                         ("bad-baud", "baud"), ("missing-replay", "no such file"),
                         ("negative-rate", "positive"), ("unreachable-ble", "AA:BB:CC"),
                         ("missing-placement", "missing"),
                         ("unknown-placement", "unknown placement")]],
    ("daq", ["record", "{dir}/no-rig.toml", "--out", "{dir}/r.mcap"], "no such rig file"),
    ("daq", ["record", "sim:abc", "--out", "{dir}/r.mcap", "--fast", "--duration", "1"],
     "integer SEED"),
    ("daq", ["record", "sim", "--out", "{dir}/r.mcap", "--duration", "-1"], "positive"),
    ("daq", ["record", "sim", "--out", "{dir}/r.mcap", "--fast"], "--duration"),
    ("daq", ["record", "{bad-scheme}", "--out", "{dir}/r.mcap", "--fast", "--duration", "1"],
     "unknown scheme"),
    ("daq", ["record", "sim", "--out", "{existing}", "--duration", "1"], "exists"),
    ("daq", ["record", "sim", "--out", "{a_file}/r.mcap", "--duration", "1"], "cannot create"),
    # daq run
    ("daq", ["run", "nope", "--rig", "sim", "--subject", "S01"], "nope"),
    ("daq", ["run", "{protocol}", "--rig", "sim", "--subject", "Jane Doe"], "pseudonymous"),
    ("daq", ["run", "{protocol}", "--rig", "sim:abc", "--subject", "S01", "--fast"],
     "integer SEED"),
    ("daq", ["run", "{protocol}", "--rig", "sim:-3", "--subject", "S01", "--fast"],
     "integer SEED >= 0"),
    ("daq", ["run", "{protocol}", "--rig", "{bad-baud}", "--subject", "S01"], "baud"),
    ("daq", ["run", "{protocol}", "--rig", "{missing-placement}", "--subject", "S01",
             "--dry-run"], "missing"),
    ("daq", ["run", "{protocol}", "--rig", "{missing-port}", "--subject", "S01", "--fast"],
     "--fast"),
    ("daq", ["run", "{protocol}", "--rig", "sim", "--subject", "S01", "--rate", "0"], "--rate"),
    ("daq", ["run", "{protocol}", "--rig", "sim", "--subject", "S01", "--age", "5"], "--age"),
    ("daq", ["run", "{protocol}", "--rig", "sim", "--subject", "S01", "--dry-run",
             "--format", "xml"], "--format"),
    ("daq", ["run", "{bad-posture}", "--rig", "sim", "--subject", "S01", "--fast",
             "--out", "{dir}/bp.mcap"], "z9"),
    ("daq", ["run", "{bad-posture}", "--rig", "sim", "--subject", "S01", "--dry-run"], "z9"),
    ("daq", ["run", "{protocol}", "--rig", "sim", "--subject", "S01", "--resume",
             "{dir}/missing.mcap"], "no such file"),
    ("daq", ["run", "{protocol}", "--rig", "sim", "--subject", "S01", "--resume", "{junk}"],
     "not an MCAP file"),
    ("daq", ["run", "{protocol}", "--rig", "sim", "--subject", "S02", "--resume",
             "{session}"], "subject S01"),
    ("daq", ["run", "{protocol}", "--rig", "sim", "--subject", "S01", "--out", "{existing}"],
     "exists"),
    ("daq", ["run", "{protocol}", "--rig", "sim", "--subject", "S01", "--fast", "--resume",
             "{session}", "--out", "{existing}"], "exists"),
    # daq decode, devices, sim-device
    ("daq", ["decode", "{dir}/missing.wit"], "no such file"),
    ("daq", ["decode", "{dir}"], "not a regular file"),
    ("daq", ["decode", "{junk}", "--out", "{dir}/x.txt"], ".csv or .parquet"),
    ("daq", ["decode", "{junk}", "--gyro-fs", "-1"], "positive"),
    ("daq", ["decode", "{junk}", "--out", "{a_file}/x.csv"], "cannot create"),
    ("daq", ["probe", "foo://x", "--fast"], "foo"),
    ("daq", ["sim-device", "--placement", "knee"], "unknown placement"),
    ("daq", ["sim-device", "--baud", "123"], "baud"),
    # analyze
    ("analyze", ["session", "{dir}/missing.mcap"], "no such file"),
    ("analyze", ["session", "{junk}"], "not an MCAP file"),
    ("analyze", ["session", "{session}", "--out", "{a_file}"], "not a folder"),
    ("analyze", ["session", "{session}", "--out", "{a_file}/report"], "cannot create"),
    ("analyze", ["group", "{session}", "{session}", "--no-fit"], "given twice"),
    ("analyze", ["group", "{session}", "--no-fit", "--out", "{dir}/g"], "at least two subjects"),
    ("analyze", ["group", "{session}", "{existing}", "--no-fit", "--out", "{dir}/g"],
     "no completed trial"),
    ("analyze", ["group", "{junk}", "{session}", "--no-fit"], "not an MCAP file"),
    ("analyze", ["model", "table", "--set", "k12=abc"], "k12"),
    ("analyze", ["model", "table", "--set", "nope=1"], "unknown model parameter"),
    ("analyze", ["model", "table", "--set", "k12=inf"], "finite"),
    ("analyze", ["model", "table", "--params", "{dir}/missing.toml"], "no such file"),
    ("analyze", ["model", "fit", "{curve}"], "non-numeric"),
    ("analyze", ["model", "curves", "--out", "{a_file}"], "not a folder"),
    ("analyze", ["demo", "--subjects", "1"], "--subjects"),
]


@pytest.mark.parametrize(("prog", "args", "word"), BAD,
                         ids=[f"{p} {' '.join(a)}" for p, a, _w in BAD])
def test_bad_input_is_one_line_on_stderr_and_exit_2(
        prog: str, args: list[str], word: str, files: dict[str, Path],
        capsys: pytest.CaptureFixture[str]) -> None:
    argv = [a.format(**{k: str(v) for k, v in files.items()}) for a in args]
    before = files["existing"].read_bytes()
    code, err = _run(prog, argv, capsys)
    assert code == 2, (argv, err)
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    assert word.lower() in lines[0].lower(), err
    assert files["existing"].read_bytes() == before  # nothing overwritten
    assert not (files["dir"] / "bp.mcap").exists()  # nothing half-written


def test_absurd_model_parameters_are_warned_about(capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _run("analyze", ["model", "table", "--set", "k12=1e308", "--format", "json"],
                     capsys)
    assert code == 0
    assert "warning: model parameter k12=1e+308" in err
