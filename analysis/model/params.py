"""Parameters and postures of the 4-DOF human-chair model (``docs/model.md``).

Masses in kg, stiffnesses in N/m, dampings in N·s/m. Mass 1 is the head, 2 the chest,
3 the waist and 4 the hips; ``ki0``/``ci0`` tie mass i to the seat (``k40``/``c40`` are the
buttocks, always in contact; ``k10..k30`` are the backrest contacts of the posture).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Nominal buttock (seat-surface) stiffness, N/m, and damping, N·s/m.
SEAT_K_N_PER_M = 49_340.0
SEAT_C_NS_PER_M = 2_475.0


@dataclass(frozen=True)
class ModelParams:
    """One parameter set of the model; defaults are the values of ``docs/model.md``.

    By default every backrest contact uses the buttock values (the seat material is the same
    everywhere); contacts absent from a posture are zeroed by the response, not here.
    """

    m1: float = 4.170
    m2: float = 15.00
    m3: float = 5.500
    m4: float = 36.00
    k12: float = 134_400.0
    c12: float = 250.0
    k23: float = 10_000.0
    c23: float = 200.0
    k34: float = 20_000.0
    c34: float = 330.0
    k24: float = 192_000.0
    c24: float = 909.1
    k40: float = SEAT_K_N_PER_M
    c40: float = SEAT_C_NS_PER_M
    k10: float = SEAT_K_N_PER_M
    c10: float = SEAT_C_NS_PER_M
    k20: float = SEAT_K_N_PER_M
    c20: float = SEAT_C_NS_PER_M
    k30: float = SEAT_K_N_PER_M
    c30: float = SEAT_C_NS_PER_M

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value) or value < 0 or (f.name.startswith("m") and value == 0):
                raise ValueError(
                    f"model parameter {f.name} must be finite and positive, got {value}"
                )

    def as_dict(self) -> dict[str, str]:
        """All parameters as strings (for session metadata), keyed by name."""
        return {f.name: f"{getattr(self, f.name):.10g}" for f in dataclasses.fields(self)}

    def replace(self, **changes: float) -> ModelParams:
        """A copy with some parameters changed; unknown names raise ``ValueError``."""
        unknown = set(changes) - set(PARAM_NAMES)
        if unknown:
            raise ValueError(
                f"unknown model parameter(s) {', '.join(sorted(unknown))}; "
                f"known: {', '.join(PARAM_NAMES)}"
            )
        return dataclasses.replace(self, **{k: float(v) for k, v in changes.items()})

    def with_contacts(self, stiffness_n_per_m: float, damping_ns_per_m: float) -> ModelParams:
        """A copy where all four seat contacts share one stiffness (N/m) and damping (N·s/m)."""
        k, c = float(stiffness_n_per_m), float(damping_ns_per_m)
        return self.replace(k10=k, k20=k, k30=k, k40=k, c10=c, c20=c, c30=c, c40=c)


#: Parameter names in a fixed order (field order of ``ModelParams``).
PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(ModelParams))


@dataclass(frozen=True)
class ModelPosture:
    """A sitting posture: the masses (1 head, 2 chest, 3 waist) touching the backrest."""

    name: str
    contacts: frozenset[int]
    label: str

    def mask(self) -> tuple[float, float, float]:
        """1.0 for each of masses 1..3 in contact with the backrest, else 0.0."""
        return tuple(1.0 if i in self.contacts else 0.0 for i in (1, 2, 3))  # type: ignore[return-value]


def _posture(name: str, contacts: Iterable[int]) -> ModelPosture:
    parts = {1: "head", 2: "chest back", 3: "waist back"}
    cs = frozenset(contacts)
    label = " + ".join(parts[i] for i in sorted(cs)) if cs else "no backrest"
    return ModelPosture(name, cs, label)


#: The postures of the study: a0 (no backrest, the plain Wan model) .. a7 (full contact).
POSTURES: dict[str, ModelPosture] = {
    p.name: p
    for p in (
        _posture("a0", ()),
        _posture("a1", (1,)),
        _posture("a2", (2,)),
        _posture("a3", (3,)),
        _posture("a4", (1, 2)),
        _posture("a5", (1, 3)),
        _posture("a6", (2, 3)),
        _posture("a7", (1, 2, 3)),
    )
}


def get_posture(posture: str | ModelPosture) -> ModelPosture:
    """Look a posture up by name (``a0``..``a7``); a ``ModelPosture`` passes through."""
    if isinstance(posture, ModelPosture):
        return posture
    try:
        return POSTURES[posture]
    except KeyError:
        raise ValueError(
            f"unknown posture {posture!r}; expected one of {', '.join(POSTURES)}"
        ) from None


def nominal_parameters() -> ModelParams:
    """The nominal parameter set of ``docs/model.md`` (Wan & Schimmels with backrest contacts)."""
    return ModelParams()


#: Body mass of the study's cohort, kg: mean, spread and range.
COHORT_MASS_MEAN_KG = 78.8
COHORT_MASS_SD_KG = 9.0
COHORT_MASS_RANGE_KG = (56.5, 95.0)


def draw_subject(seed: int) -> ModelParams:
    """A simulated subject, reproducible from ``seed``.

    Distribution:

    - body mass ~ Normal(78.8 kg, 9 kg) truncated (by redrawing) to the cohort's 56.5-95 kg;
      the four segment masses scale by ``body_mass / 78.8`` (so the cohort mean subject has
      the nominal segment masses);
    - every internal stiffness and damping is multiplied by an independent log-normal factor
      ``exp(N(0, 0.15))`` (about ±15 %), stiffnesses also by ``sqrt(mass scale)`` so heavier
      subjects are stiffer and the resonance does not drift with mass alone;
    - the seat contacts (buttocks and backrest) share one log-normal factor for stiffness and
      one for damping, since the seat material is the same everywhere.
    """
    rng = np.random.default_rng(seed)
    lo, hi = COHORT_MASS_RANGE_KG
    while True:
        body_mass = float(rng.normal(COHORT_MASS_MEAN_KG, COHORT_MASS_SD_KG))
        if lo <= body_mass <= hi:
            break
    scale = body_mass / COHORT_MASS_MEAN_KG
    base = nominal_parameters()
    sigma = 0.15
    changes: dict[str, float] = {f"m{i}": getattr(base, f"m{i}") * scale for i in range(1, 5)}
    for name in ("k12", "k23", "k34", "k24"):
        changes[name] = getattr(base, name) * math.sqrt(scale) * math.exp(rng.normal(0, sigma))
    for name in ("c12", "c23", "c34", "c24"):
        changes[name] = getattr(base, name) * math.exp(rng.normal(0, sigma))
    k_seat = base.k40 * math.sqrt(scale) * math.exp(rng.normal(0, sigma))
    c_seat = base.c40 * math.exp(rng.normal(0, sigma))
    return base.replace(**changes).with_contacts(k_seat, c_seat)


def parse_assignments(items: Iterable[str]) -> dict[str, float]:
    """Parse ``NAME=VALUE`` strings (as given to ``--set``) into a dict; raises ``ValueError``."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"expected NAME=VALUE, got {item!r}")
        if name not in PARAM_NAMES:
            raise ValueError(f"unknown model parameter {name!r}; known: {', '.join(PARAM_NAMES)}")
        try:
            out[name] = float(value)
        except ValueError:
            raise ValueError(f"value of {name} is not a number: {value!r}") from None
    return out


def load_params(path: str | Path, base: ModelParams | None = None) -> ModelParams:
    """Read parameter values from a TOML file (top-level keys or a ``[model]`` table).

    Raises ``ValueError`` with a one-line message for unreadable files or unknown names.
    """
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"cannot read parameter file {path}: {exc}") from None
    table = data.get("model", data)
    if not isinstance(table, Mapping):
        raise ValueError(f"{path}: [model] must be a table")
    values: dict[str, float] = {}
    for name, value in table.items():
        if name not in PARAM_NAMES:
            raise ValueError(f"{path}: unknown model parameter {name!r}")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{path}: {name} must be a number, got {value!r}")
        values[name] = float(value)
    return (base or nominal_parameters()).replace(**values)
