"""`analyze model` commands: the 4-DOF human-chair model's posture table, curves, design studies.

Every command takes model parameters from ``--params FILE.toml`` (keys as in
``analysis.model.ModelParams``, top level or under ``[model]``) and ``--set NAME=VALUE``
(applied after the file).
"""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Iterator
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from daq.cli_errors import check_out_dir, fail, os_error_text, staged_dir

if TYPE_CHECKING:  # numpy, pandas and the model (scipy) load in the commands, not for --help
    import numpy as np
    import pandas as pd

    from analysis import model as m

_SET = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override a model parameter, e.g. --set k12=130000 (repeatable)."),
]
_PARAMS = Annotated[
    Path | None, typer.Option("--params", help="TOML file of model parameter values.")
]


class TextFormat(StrEnum):
    text = "text"
    json = "json"
    csv = "csv"


class TextJson(StrEnum):
    text = "text"
    json = "json"


class ObjectiveName(StrEnum):
    peak = "peak"
    area = "area"


#: A parameter this many times its nominal value (or a fraction of it) is warned about.
_PLAUSIBLE_FACTOR = 1e3


def _parameters(params_file: Path | None, sets: list[str] | None) -> m.ModelParams:
    from analysis import model as m

    if params_file is not None and not params_file.is_file():
        raise fail(f"--params: {params_file}: no such file")
    try:
        base = m.load_params(params_file) if params_file else m.nominal_parameters()
        p = base.replace(**m.parse_assignments(sets or []))
    except ValueError as exc:
        raise fail(str(exc)) from None
    nominal = m.nominal_parameters().as_dict()
    for name, text in p.as_dict().items():
        value, ref = float(text), float(nominal[name])
        if not math.isfinite(value):
            raise fail(f"model parameter {name}={text} is not a finite number")
        if ref and value and not 1 / _PLAUSIBLE_FACTOR <= abs(value / ref) <= _PLAUSIBLE_FACTOR:
            typer.echo(f"warning: model parameter {name}={value:g} is {abs(value / ref):.3g} "
                       f"times its nominal {ref:g}: the model's numbers may mean little",
                       err=True)
    return p


@contextlib.contextmanager
def _writing(out: Path) -> Iterator[Path]:
    """Write into a temporary folder moved into ``out`` when complete; a write error is one
    line and leaves ``out`` as it was."""
    try:
        with staged_dir(out) as tmp:
            yield tmp
    except OSError as exc:
        raise fail(f"cannot write to {out}: {os_error_text(exc)}; nothing was written",
                   code=1) from None


def _posture(name: str) -> str:
    from analysis import model as m

    if name not in m.POSTURES:
        raise fail(f"unknown posture {name!r}; expected one of {', '.join(m.POSTURES)}")
    return name


def _rich_table(title: str, df: pd.DataFrame, formats: dict[str, str]) -> None:
    import pandas as pd
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for col in df.columns:
        table.add_column(col, justify="left" if pd.api.types.is_string_dtype(df[col]) else "right")
    for row in df.itertuples(index=False):
        cells = [
            format(v, formats[c]) if c in formats and not isinstance(v, str) else str(v)
            for c, v in zip(df.columns, row, strict=True)
        ]
        table.add_row(*cells)
    Console(width=120).print(table)


model_app = typer.Typer(
    help="The 4-DOF human-chair model: posture table, STHT curves, backrest design, fitting.",
    no_args_is_help=True,
    rich_markup_mode=None,
)


@model_app.command("table")
def table_cmd(
    fmt: Annotated[TextFormat, typer.Option("--format", help="Output format.")] = TextFormat.text,
    params_file: _PARAMS = None,
    sets: _SET = None,
) -> None:
    """Peak STHT, resonance and peak reduction vs a0 for every posture (1-20 Hz)."""
    from analysis import model as m

    result = m.posture_table(_parameters(params_file, sets))
    if fmt is TextFormat.json:
        typer.echo(json.dumps(result.to_records(), indent=2))
    elif fmt is TextFormat.csv:
        typer.echo(result.to_pandas().to_csv(index=False, float_format="%.6g"), nl=False)
    else:
        _rich_table(
            "Model STHT by posture (1-20 Hz)",
            result.to_pandas(),
            {"peak": ".4f", "resonance_hz": ".3f", "reduction_pct": ".2f"},
        )


@model_app.command("curves")
def curves_cmd(
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("out/model"),
    params_file: _PARAMS = None,
    sets: _SET = None,
) -> None:
    """STHT curves 1-20 Hz of every posture as CSV, with a curves figure and a peaks figure."""
    from analysis import model as m
    from analysis.model import figures

    p = _parameters(params_file, sets)
    check_out_dir(out)
    curves = m.curves_table(p)
    table = m.posture_table(p)
    with _writing(out) as tmp:
        curves.to_csv(tmp / "stht_curves.csv", index=False, float_format="%.8g")
        table.to_pandas().to_csv(tmp / "posture_table.csv", index=False, float_format="%.8g")
        figures.save_figure(figures.plot_stht_curves(curves), tmp / "stht_curves.png")
        figures.save_figure(figures.plot_posture_peaks(table), tmp / "posture_peaks.png")
    for name in ("stht_curves.csv", "posture_table.csv", "stht_curves.png", "posture_peaks.png"):
        typer.echo(str(out / name))


@model_app.command("sweep")
def sweep_cmd(
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("out/model"),
    n_k: Annotated[int, typer.Option("--n-k", min=2, help="Stiffness grid points.")] = 60,
    n_c: Annotated[int, typer.Option("--n-c", min=2, help="Damping grid points.")] = 60,
    params_file: _PARAMS = None,
    sets: _SET = None,
) -> None:
    """Full-contact (a7) sweep of contact stiffness and damping: surfaces as CSV and figures."""
    from analysis import model as m
    from analysis.model import figures

    p = _parameters(params_file, sets)
    check_out_dir(out)
    result = m.sweep(p, n_k=n_k, n_c=n_c)
    optima = [m.optimize("peak", p), m.optimize("area", p)]
    names = ["sweep.csv"]
    with _writing(out) as tmp:
        result.to_pandas().to_csv(tmp / "sweep.csv", index=False, float_format="%.8g")
        for surface in ("peak", "resonance_hz", "area"):
            names.append(f"sweep_{surface}.png")
            figures.save_figure(figures.plot_sweep(result, surface, optima=optima),
                                tmp / names[-1])
    for name in names:
        typer.echo(str(out / name))


@model_app.command("optimize")
def optimize_cmd(
    objective: Annotated[
        ObjectiveName, typer.Option("--objective", help="peak: periodic; area: non-periodic.")
    ] = ObjectiveName.peak,
    fmt: Annotated[TextJson, typer.Option("--format", help="Output format.")] = TextJson.text,
    params_file: _PARAMS = None,
    sets: _SET = None,
) -> None:
    """Backrest (K, C) in the box of docs/model.md minimising peak STHT or the area under it."""
    from analysis import model as m

    result = m.optimize(objective.value, _parameters(params_file, sets))
    if fmt is TextJson.json:
        typer.echo(json.dumps(result.to_dict(), indent=2))
        return
    where = "on the boundary of the box" if result.on_boundary else "inside the box"
    typer.echo(
        f"objective {result.objective}: K = {result.stiffness_n_per_m:.0f} N/m, "
        f"C = {result.damping_ns_per_m:.0f} N·s/m ({where})\n"
        f"peak STHT {result.peak:.4f} at {result.resonance_hz:.3f} Hz, "
        f"area {result.area:.4f} Hz"
    )


def _read_curve(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    import numpy as np
    import pandas as pd

    try:
        df = pd.read_csv(path)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise fail(f"cannot read curve {path}: {exc}") from None
    f_col = next((c for c in ("frequency_hz", "freq_hz", "f_hz") if c in df.columns), None)
    m_col = next((c for c in ("magnitude", "stht", "transmissibility") if c in df.columns), None)
    if f_col is None or m_col is None:
        raise fail(f"{path}: need columns frequency_hz and magnitude "
                   f"(found {', '.join(df.columns)})")
    try:
        f = df[f_col].to_numpy(dtype=float)
        mag = df[m_col].to_numpy(dtype=float)
        phase = None
        if "phase_rad" in df.columns:
            phase = df["phase_rad"].to_numpy(dtype=float)
        elif "phase_deg" in df.columns:
            phase = np.deg2rad(df["phase_deg"].to_numpy(dtype=float))
    except ValueError:
        raise fail(f"{path}: non-numeric values in the curve") from None
    return f, mag, phase


def _parse_bounds(items: list[str]) -> dict[str, tuple[float, float]]:
    out: dict[str, tuple[float, float]] = {}
    for item in items:
        name, _, rng = item.partition("=")
        lo, sep, hi = rng.partition(":")
        try:
            if not sep:
                raise ValueError
            out[name.strip()] = (float(lo), float(hi))
        except ValueError:
            raise fail(f"expected --bound NAME=LOW:HIGH, got {item!r}") from None
    return out


@model_app.command("fit")
def fit_cmd(
    curve: Annotated[
        Path, typer.Argument(help="CSV: frequency_hz, magnitude[, phase_rad|phase_deg].")
    ],
    params: Annotated[
        str | None,
        typer.Option(
            "--params",
            help="Parameters to fit, comma separated (default k40,c40,k24,c24); "
            "or a TOML file of starting values.",
        ),
    ] = None,
    fit_names: Annotated[
        str | None, typer.Option("--fit", help="Parameters to fit, comma separated.")
    ] = None,
    bound: Annotated[
        list[str] | None, typer.Option("--bound", help="NAME=LOW:HIGH bounds (repeatable).")
    ] = None,
    posture: Annotated[str, typer.Option("--posture", help="Posture of the curve.")] = "a0",
    no_phase: Annotated[bool, typer.Option("--no-phase", help="Fit magnitude only.")] = False,
    fmt: Annotated[TextJson, typer.Option("--format", help="Output format.")] = TextJson.text,
    sets: _SET = None,
) -> None:
    """Fit model parameters to a measured STHT curve; report values, standard errors, residual."""
    from analysis import model as m

    # The issue writes `fit CURVE.csv --params ...` for the parameters to fit, while every
    # other command uses --params for a TOML file: accept both, told apart by the .toml suffix.
    params_file = Path(params) if params and params.endswith(".toml") else None
    names_text = fit_names or (params if params and params_file is None else None)
    names = (
        [n.strip() for n in names_text.split(",") if n.strip()]
        if names_text
        else list(m.DEFAULT_FIT_PARAMS)
    )
    start = _parameters(params_file, sets)
    f, mag, phase = _read_curve(curve)
    try:
        result = m.fit(
            f, mag, None if no_phase else phase, names, _parse_bounds(bound or []),
            posture=_posture(posture), initial=start,
        )  # fmt: skip
    except ValueError as exc:
        raise fail(str(exc)) from None
    if fmt is TextJson.json:
        typer.echo(json.dumps(result.to_dict(), indent=2))
        return
    _rich_table(
        f"Fit of {curve.name} (posture {result.posture}, {result.n_points} points, "
        f"{'magnitude and phase' if result.used_phase else 'magnitude'})",
        result.to_pandas(),
        {"value": ".6g", "stderr": ".3g", "initial": ".6g", "lower": ".4g", "upper": ".4g"},
    )
    typer.echo(
        f"residual rms {result.residual_rms:.4g}, R² {result.r_squared:.4f}, "
        f"{'converged' if result.success else 'NOT converged'}: {result.message}"
    )


def register(app: typer.Typer) -> None:
    """Add the ``model`` sub-app to ``app``."""
    app.add_typer(model_app, name="model")
