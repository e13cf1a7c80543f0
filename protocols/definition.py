"""Protocol definitions: TOML files, their validation, and the plan they expand to.

A protocol is data. Loading it validates every key (errors name the key and the reason);
``expand_plan`` turns it into the list of trials a subject goes through, each with a stable id
(``a0-1.50hz-r1``) that does not depend on the order, so that a resumed session can tell which
trials are already done.

Per-posture limits (``max_frequency_hz``) are handled by ``above_limit``: ``"skip"`` plans the
trial as skipped with the posture's ``limit_reason``; ``"confirm"`` keeps the trial but makes the
runner ask the operator to confirm it before the hold (``--yes`` confirms).
"""

from __future__ import annotations

import json
import re
import tomllib
from dataclasses import asdict, dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

#: Names of the protocols shipped as package data.
SHIPPED = ("paper", "demo")

ORDERS = ("sequential", "random", "latin_square")


class ProtocolError(ValueError):
    """A protocol file that cannot be used; the message names the key and the reason."""


@dataclass(frozen=True)
class Posture:
    """A posture of the subject and what the operator tells the subject to do."""

    name: str
    instruction: str
    max_frequency_hz: float | None = None  #: above this, the limit applies
    above_limit: str = "confirm"  #: "confirm" (ask the operator) or "skip"
    limit_reason: str = ""


@dataclass(frozen=True)
class ExposureLimits:
    """Cumulative seat VDV (ISO 2631-1, Wk) thresholds of a session, m/s^1.75."""

    action_vdv_m_s175: float = 9.1
    limit_vdv_m_s175: float = 21.0


@dataclass(frozen=True)
class ProtocolDefinition:
    """A validated protocol definition (times in s, frequencies in Hz)."""

    name: str
    description: str
    frequencies_hz: tuple[float, ...]
    postures: tuple[Posture, ...]
    repeats: int
    hold_s: float
    rest_s: float
    settle_s: float
    amplitude_mm: float
    order: str
    seed: int
    frequency_tolerance_hz: float
    lock_timeout_s: float
    exposure: ExposureLimits
    text: str = field(default="", repr=False)  #: the TOML source, recorded in the session
    source: str = ""

    def posture(self, name: str) -> Posture:
        """The posture called ``name``."""
        for p in self.postures:
            if p.name == name:
                return p
        raise KeyError(name)


@dataclass(frozen=True)
class Trial:
    """One planned trial: a hold in one posture at one frequency, then a rest."""

    trial_id: str
    posture: str
    frequency_hz: float
    repeat: int
    hold_s: float
    rest_s: float
    settle_s: float
    status: str = "planned"  #: planned | skipped (by a per-posture limit)
    reason: str = ""
    confirm: str = ""  #: a question the operator must confirm before this trial, or ""


@dataclass(frozen=True)
class Plan:
    """The trials of one subject's session, in order."""

    protocol: str
    subject: str
    trials: tuple[Trial, ...]

    @property
    def total_s(self) -> float:
        """Planned duration: every hold and rest of the trials to run, s."""
        return float(sum(t.hold_s + t.rest_s for t in self.trials if t.status == "planned"))

    def to_dict(self) -> dict[str, Any]:
        """The dry-run document: ``trials`` and ``total_s``."""
        return {
            "protocol": self.protocol,
            "subject": self.subject,
            "trials": [asdict(t) for t in self.trials],
            "total_s": self.total_s,
        }

    def to_json(self) -> str:
        """``to_dict`` as indented JSON."""
        return json.dumps(self.to_dict(), indent=2)

    def to_pandas(self) -> Any:
        """The trials as a table, one row per trial."""
        import pandas as pd

        return pd.DataFrame([asdict(t) for t in self.trials])


def trial_id(posture: str, frequency_hz: float, repeat: int) -> str:
    """Stable id of a trial, independent of the order: ``a0-1.50hz-r1``."""
    return f"{posture}-{frequency_hz:.2f}hz-r{repeat}"


# -- loading and validation ------------------------------------------------------------------

_TOP_KEYS = {"protocol", "postures", "exposure"}
_PROTOCOL_KEYS = {
    "name", "description", "frequencies_hz", "repeats", "hold_s", "rest_s", "settle_s",
    "amplitude_mm", "order", "seed", "frequency_tolerance_hz", "lock_timeout_s",
}
_POSTURE_KEYS = {"instruction", "max_frequency_hz", "above_limit", "limit_reason"}
_EXPOSURE_KEYS = {"action_vdv_m_s175", "limit_vdv_m_s175"}


def _err(source: str, key: str, reason: str) -> ProtocolError:
    return ProtocolError(f"{source}: {key}: {reason}")


def _number(src: str, table: dict[str, Any], key: str, prefix: str, *, default: float | None,
            positive: bool = True, allow_zero: bool = False) -> float:
    full = f"{prefix}.{key}"
    if key not in table:
        if default is None:
            raise _err(src, full, "missing (required)")
        return default
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _err(src, full, f"must be a number, got {v!r}")
    v = float(v)
    if not np.isfinite(v):
        raise _err(src, full, "must be finite")
    if positive and (v < 0 or (v == 0 and not allow_zero)):
        raise _err(src, full, f"must be {'>= 0' if allow_zero else '> 0'}, got {v:g}")
    return v


def _unknown(src: str, table: dict[str, Any], allowed: set[str], prefix: str) -> None:
    for k in table:
        if k not in allowed:
            where = f"{prefix}.{k}" if prefix else k
            raise _err(src, where, f"unknown key (allowed: {', '.join(sorted(allowed))})")


def parse_protocol(text: str, source: str = "<protocol>") -> ProtocolDefinition:
    """Parse and validate a protocol from TOML ``text``; raises ``ProtocolError``."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _err(source, "toml", f"not valid TOML ({exc})") from None
    _unknown(source, doc, _TOP_KEYS, "")
    p = doc.get("protocol")
    if not isinstance(p, dict):
        raise _err(source, "protocol", "missing table [protocol]")
    _unknown(source, p, _PROTOCOL_KEYS, "protocol")

    name = p.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise _err(source, "protocol.name", "must be a non-empty string")
    description = p.get("description", "")
    if not isinstance(description, str):
        raise _err(source, "protocol.description", "must be a string")

    freqs = p.get("frequencies_hz")
    if freqs is None:
        raise _err(source, "protocol.frequencies_hz", "missing (required)")
    if not isinstance(freqs, list) or not freqs:
        raise _err(source, "protocol.frequencies_hz", "must be a non-empty list of numbers")
    fl: list[float] = []
    for i, f in enumerate(freqs):
        if isinstance(f, bool) or not isinstance(f, int | float) or not f > 0:
            raise _err(source, f"protocol.frequencies_hz[{i}]",
                       f"must be a positive number, got {f!r}")
        fl.append(float(f))
    ids = [f"{f:.2f}" for f in fl]
    if len(set(ids)) != len(ids):
        raise _err(source, "protocol.frequencies_hz", "frequencies must be distinct (to 0.01 Hz)")

    repeats = p.get("repeats", 1)
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise _err(source, "protocol.repeats", f"must be an integer >= 1, got {repeats!r}")
    hold_s = _number(source, p, "hold_s", "protocol", default=None)
    rest_s = _number(source, p, "rest_s", "protocol", default=None, allow_zero=True)
    settle_s = _number(source, p, "settle_s", "protocol", default=0.0, allow_zero=True)
    if settle_s >= hold_s:
        raise _err(source, "protocol.settle_s",
                   f"must be shorter than hold_s ({settle_s:g} >= {hold_s:g})")
    amplitude_mm = _number(source, p, "amplitude_mm", "protocol", default=None)
    tol = _number(source, p, "frequency_tolerance_hz", "protocol", default=0.1)
    lock_timeout_s = _number(source, p, "lock_timeout_s", "protocol", default=30.0)

    order = p.get("order", "sequential")
    if order not in ORDERS:
        raise _err(source, "protocol.order", f"must be one of {', '.join(ORDERS)}, got {order!r}")
    seed = p.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _err(source, "protocol.seed", f"must be an integer >= 0, got {seed!r}")
    if order == "random" and "seed" not in p:
        raise _err(source, "protocol.seed", "required when order = \"random\"")

    pt = doc.get("postures")
    if not isinstance(pt, dict) or not pt:
        raise _err(source, "postures", "missing: at least one [postures.NAME] table")
    postures: list[Posture] = []
    for pname, body in pt.items():
        prefix = f"postures.{pname}"
        if not re.fullmatch(r"[A-Za-z0-9_]+", pname):
            raise _err(source, prefix, "posture names are letters, digits and _")
        if not isinstance(body, dict):
            raise _err(source, prefix, "must be a table")
        _unknown(source, body, _POSTURE_KEYS, prefix)
        instr = body.get("instruction")
        if not isinstance(instr, str) or not instr.strip():
            raise _err(source, f"{prefix}.instruction", "missing: what to tell the subject")
        maxf = None
        if "max_frequency_hz" in body:
            maxf = _number(source, body, "max_frequency_hz", prefix, default=None)
        above = body.get("above_limit", "confirm")
        if above not in ("confirm", "skip"):
            raise _err(source, f"{prefix}.above_limit",
                       f"must be \"confirm\" or \"skip\", got {above!r}")
        reason = body.get("limit_reason", "")
        if not isinstance(reason, str):
            raise _err(source, f"{prefix}.limit_reason", "must be a string")
        if maxf is not None and not reason:
            reason = f"{pname} is limited to {maxf:g} Hz"
        postures.append(Posture(pname, instr.strip(), maxf, above, reason))

    ex = doc.get("exposure", {})
    if not isinstance(ex, dict):
        raise _err(source, "exposure", "must be a table")
    _unknown(source, ex, _EXPOSURE_KEYS, "exposure")
    action = _number(source, ex, "action_vdv_m_s175", "exposure", default=9.1)
    limit = _number(source, ex, "limit_vdv_m_s175", "exposure", default=21.0)
    if limit < action:
        raise _err(source, "exposure.limit_vdv_m_s175",
                   f"must be >= the action value ({limit:g} < {action:g})")

    return ProtocolDefinition(
        name=name, description=description, frequencies_hz=tuple(fl),
        postures=tuple(postures), repeats=repeats, hold_s=hold_s, rest_s=rest_s,
        settle_s=settle_s, amplitude_mm=amplitude_mm, order=order, seed=seed,
        frequency_tolerance_hz=tol, lock_timeout_s=lock_timeout_s,
        exposure=ExposureLimits(action, limit), text=text, source=source,
    )


def load_protocol(name_or_path: str | Path) -> ProtocolDefinition:
    """Load a shipped protocol (``paper``, ``demo``) or a TOML file; raises ``ProtocolError``."""
    s = str(name_or_path)
    if s in SHIPPED:
        text = resources.files("protocols").joinpath(f"{s}.toml").read_text("utf-8")
        return parse_protocol(text, f"{s}.toml")
    path = Path(s)
    if not path.is_file():
        raise ProtocolError(
            f"{s}: no such protocol file (shipped protocols: {', '.join(SHIPPED)})")
    try:
        text = path.read_text("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ProtocolError(f"{s}: cannot read ({exc})") from None
    return parse_protocol(text, str(path))


# -- plan expansion --------------------------------------------------------------------------

def subject_number(subject: str) -> int:
    """The number in a subject id (``S03`` -> 3), used by the Latin square; raises ValueError."""
    m = re.search(r"(\d+)\D*$", subject)
    if not m:
        raise ValueError(f"subject id {subject!r} has no number (needed by order = latin_square)")
    return int(m.group(1))


def balanced_latin_square(n: int) -> list[list[int]]:
    """Williams' balanced Latin square: each condition follows each other equally often.

    ``n`` rows for even ``n``; ``2n`` rows (each row and its reverse) for odd ``n``.
    """
    base = [0]
    lo, hi = 1, n - 1
    while len(base) < n:
        base.append(lo)
        lo += 1
        if len(base) < n:
            base.append(hi)
            hi -= 1
    rows = [[(b + r) % n for b in base] for r in range(n)]
    if n % 2:
        rows += [row[::-1] for row in rows]
    return rows


def _posture_order(protocol: ProtocolDefinition, subject: str) -> list[Posture]:
    ps = list(protocol.postures)
    if protocol.order != "latin_square":
        return ps
    rows = balanced_latin_square(len(ps))
    row = rows[(subject_number(subject) - 1) % len(rows)]
    return [ps[i] for i in row]


def expand_plan(protocol: ProtocolDefinition, subject: str) -> Plan:
    """The trials of ``subject`` in order.

    ``sequential``: posture by posture (as listed), within a posture repeat by repeat, each
    repeat sweeping the frequencies as listed. ``latin_square``: the same, with the postures in
    the order of the balanced Latin square row of the subject's number. ``random``: every trial
    shuffled by a generator seeded with ``seed`` (the same for every subject).
    Raises ``ValueError`` when a Latin square needs a subject number that the id lacks.
    """
    trials: list[Trial] = []
    for posture in _posture_order(protocol, subject):
        for rep in range(1, protocol.repeats + 1):
            for f in protocol.frequencies_hz:
                status, reason, confirm = "planned", "", ""
                if posture.max_frequency_hz is not None and f > posture.max_frequency_hz + 1e-9:
                    if posture.above_limit == "skip":
                        status, reason = "skipped", posture.limit_reason
                    else:
                        confirm = (f"{posture.limit_reason}. Run {posture.name} at {f:g} Hz "
                                   "anyway?")
                trials.append(Trial(
                    trial_id(posture.name, f, rep), posture.name, f, rep,
                    protocol.hold_s, protocol.rest_s, protocol.settle_s, status, reason, confirm,
                ))
    if protocol.order == "random":
        rng = np.random.default_rng(protocol.seed)
        trials = [trials[i] for i in rng.permutation(len(trials))]
    trials = _no_rest_after_last(trials)
    return Plan(protocol.name, subject, tuple(trials))


def _no_rest_after_last(trials: list[Trial]) -> list[Trial]:
    """Skipped trials take no time, and there is no rest after the last trial that runs."""
    out = [replace(t, hold_s=0.0, rest_s=0.0, settle_s=0.0) if t.status == "skipped" else t
           for t in trials]
    for i in range(len(out) - 1, -1, -1):
        if out[i].status == "planned":
            out[i] = replace(out[i], rest_s=0.0)
            break
    return out


def remaining(plan: Plan, done_ids: set[str]) -> Plan:
    """The plan without the trials in ``done_ids`` (for ``--resume``)."""
    left = [t for t in plan.trials if t.trial_id not in done_ids]
    return Plan(plan.protocol, plan.subject, tuple(_no_rest_after_last(left)))
