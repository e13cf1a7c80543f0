"""`analyze model ...` on the real app."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib.image import imread
from typer.testing import CliRunner

from analysis.cli import app
from analysis.model import POSTURES, nominal_parameters, optimize, posture_table, stht

runner = CliRunner()


def test_table_json_matches_library() -> None:
    res = runner.invoke(app, ["model", "table", "--format", "json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert [set(r) for r in rows] == [{"posture", "peak", "resonance_hz", "reduction_pct"}] * 8
    expected = posture_table().to_records()
    assert [r["posture"] for r in rows] == list(POSTURES)
    for got, want in zip(rows, expected, strict=True):
        assert got["peak"] == pytest.approx(want["peak"], rel=1e-12)


def test_table_text_and_csv() -> None:
    res = runner.invoke(app, ["model", "table"])
    assert res.exit_code == 0
    for name in POSTURES:
        assert name in res.stdout
    res = runner.invoke(app, ["model", "table", "--format", "csv"])
    lines = res.stdout.strip().splitlines()
    assert lines[0] == "posture,label,peak,resonance_hz,reduction_pct"
    assert len(lines) == 9


def test_overrides_from_set_and_toml(tmp_path: Path) -> None:
    soft = posture_table(nominal_parameters().replace(k40=40_000.0)).to_records()
    res = runner.invoke(app, ["model", "table", "--format", "json", "--set", "k40=40000"])
    assert json.loads(res.stdout)[0]["peak"] == pytest.approx(soft[0]["peak"], rel=1e-12)
    toml = tmp_path / "p.toml"
    toml.write_text("[model]\nk40 = 40000\n")
    res = runner.invoke(app, ["model", "table", "--format", "json", "--params", str(toml)])
    assert json.loads(res.stdout)[0]["peak"] == pytest.approx(soft[0]["peak"], rel=1e-12)


@pytest.mark.parametrize(
    "args",
    [
        ["model", "table", "--set", "k99=1"],
        ["model", "table", "--set", "k40=soft"],
        ["model", "table", "--params", "/nonexistent.toml"],
        ["model", "fit", "/nonexistent.csv"],
        ["model", "optimize", "--objective", "comfort"],
    ],
)
def test_bad_input_exits_2_without_traceback(args: list[str]) -> None:
    res = runner.invoke(app, args)
    assert res.exit_code == 2
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)


def test_optimize_json_keys() -> None:
    res = runner.invoke(app, ["model", "optimize", "--objective", "area", "--format", "json"])
    assert res.exit_code == 0, res.output
    got = json.loads(res.stdout)
    assert set(got) == {
        "objective", "stiffness_n_per_m", "damping_ns_per_m", "peak", "resonance_hz",
        "area", "on_boundary",
    }  # fmt: skip
    want = optimize("area")
    assert got["stiffness_n_per_m"] == want.stiffness_n_per_m
    assert got["on_boundary"] is want.on_boundary
    res = runner.invoke(app, ["model", "optimize"])
    assert "N/m" in res.stdout
    assert "peak" in res.stdout


def _png_ok(path: Path) -> None:
    img = imread(path)
    assert img.shape[0] > 400
    assert img.shape[1] > 400
    assert img[..., :3].std() > 0.05  # not a blank canvas


def test_curves_writes_csv_and_figures(tmp_path: Path) -> None:
    res = runner.invoke(app, ["model", "curves", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    df = pd.read_csv(tmp_path / "stht_curves.csv")
    assert list(df.columns) == ["frequency_hz", *POSTURES]
    assert df["frequency_hz"].iloc[0] == 1.0
    assert df["frequency_hz"].iloc[-1] == 20.0
    i = 500
    want = abs(stht(nominal_parameters(), "a5", [df["frequency_hz"][i]])[0])
    assert df["a5"][i] == pytest.approx(want, rel=1e-7)
    for name in ("stht_curves.png", "posture_peaks.png"):
        _png_ok(tmp_path / name)


def test_sweep_writes_surfaces(tmp_path: Path) -> None:
    res = runner.invoke(app, ["model", "sweep", "--out", str(tmp_path), "--n-k", "6", "--n-c", "5"])
    assert res.exit_code == 0, res.output
    df = pd.read_csv(tmp_path / "sweep.csv")
    assert len(df) == 30
    assert df["stiffness_n_per_m"].min() == 37_000
    assert df["damping_ns_per_m"].max() == 3_300
    for name in ("sweep_peak.png", "sweep_resonance_hz.png", "sweep_area.png"):
        _png_ok(tmp_path / name)


def test_fit_recovers_from_csv(tmp_path: Path) -> None:
    truth = nominal_parameters().replace(k40=41_000.0, c40=2_100.0)
    f = np.arange(1.0, 20.01, 0.5)
    h = stht(truth, "a2", f)
    curve = tmp_path / "curve.csv"
    pd.DataFrame(
        {"frequency_hz": f, "magnitude": np.abs(h), "phase_deg": np.degrees(np.angle(h))}
    ).to_csv(curve, index=False)
    args = ["model", "fit", str(curve), "--params", "k40,c40", "--posture", "a2"]
    res = runner.invoke(app, [*args, "--format", "json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    values = {p["name"]: p["value"] for p in out["parameters"]}
    assert values["k40"] == pytest.approx(41_000.0, rel=1e-5)
    assert values["c40"] == pytest.approx(2_100.0, rel=1e-5)
    assert out["used_phase"] is True
    res = runner.invoke(app, args)
    assert res.exit_code == 0
    assert "residual rms" in res.stdout
