"""Faults of the rig itself, for ``daq check``: a tap, a loose patch, a seat that does not follow
the plate, a noisy part, a patch stuck on upside down, a link whose delay drifts, a silent part.

The byte-level faults (``corrupt``, ``drop``, ``stall``, ``disconnect``) and artefacts live in
``world.py`` and ``device.py``; these are the mechanical and timing faults a rig check must
catch. Each is an ``InjectedFault`` of the world, applied from its ``t_ns`` on:

- ``tap`` (``amplitude_g=1.0``, ``width_s=0.025``): the operator's knuckle on the plate, a
  smooth vertical pulse that every patch resting on the rig sees at the same instant.
- ``loose`` (``clip_g=0.05``): the patch lifts off its surface when the surface accelerates
  downwards faster than the loose adhesive holds it: the vertical motion is cut at ``-clip_g``.
- ``seat_decoupled`` (``gain=0.7``, ``lag_deg=20``): the seat moves less than the plate, late.
- ``noisy`` (``factor=10``): the part's noise density times ``factor``.
- ``upside_down``: the patch turned over (half a turn about an axis across gravity), so it reads
  gravity with the opposite sign on every axis.
- ``drift`` (``ms_per_min=3.0``): the link's delay grows steadily (a buffering adapter, a
  Bluetooth connection interval that changes), so the host stamps the samples ever later.
- ``silent``: the part sends nothing from then on, but stays connected.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray


class FaultLike(Protocol):
    """What a fault of the world (``daq.sim.world.InjectedFault``) carries."""

    kind: str
    placement: str
    t_ns: int
    params: dict[str, Any]

RIG_FAULT_KINDS = ("tap", "loose", "seat_decoupled", "noisy", "upside_down", "drift", "silent")
#: rig faults that act on the bytes (the device applies them), not on the physics
DEVICE_RIG_FAULTS = ("drift", "silent")


def _param(f: FaultLike, key: str, default: float) -> float:
    return float(f.params.get(key, default))


def vertical_g(faults: Sequence[FaultLike], placement: str, t_ns: NDArray[np.int64],
               vertical: NDArray[np.float64]) -> NDArray[np.float64]:
    """The vertical specific force (g, gravity included) of ``placement`` with taps and a loose
    patch applied."""
    out = vertical
    for f in faults:
        if f.kind == "tap":
            width = _param(f, "width_s", 0.025) * 1e9
            tau = (t_ns - f.t_ns) / width
            inside = (tau >= 0) & (tau < 1)
            if inside.any():
                out = out.copy() if out is vertical else out
                out[inside] += _param(f, "amplitude_g", 1.0) * np.sin(np.pi * tau[inside]) ** 2
    for f in faults:
        if f.kind == "loose" and f.placement == placement:
            after = t_ns >= f.t_ns
            if after.any():
                out = out.copy() if out is vertical else out
                clip = _param(f, "clip_g", 0.05)
                out[after] = 1.0 + np.maximum(out[after] - 1.0, -clip)
    return out


def seat_follows(faults: Sequence[FaultLike], t_ns: NDArray[np.int64],
                 amp_g: NDArray[np.float64],
                 phase: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The seat's drive amplitude (g) and phase (rad) with a ``seat_decoupled`` fault applied."""
    for f in faults:
        if f.kind == "seat_decoupled":
            after = t_ns >= f.t_ns
            if after.any():
                amp_g = np.where(after, amp_g * _param(f, "gain", 0.7), amp_g)
                phase = np.where(after, phase - math.radians(_param(f, "lag_deg", 20.0)), phase)
    return amp_g, phase


def noise_factor(faults: Sequence[FaultLike], placement: str,
                 t_ns: NDArray[np.int64]) -> NDArray[np.float64] | float:
    """What the part's noise is multiplied by at times ``t_ns`` (1.0 without a ``noisy``)."""
    factor: NDArray[np.float64] | float = 1.0
    for f in faults:
        if f.kind == "noisy" and f.placement == placement:
            factor = factor * np.where(t_ns >= f.t_ns, _param(f, "factor", 10.0), 1.0)
    return factor


def turned_over(rotation: NDArray[np.float64]) -> NDArray[np.float64]:
    """A patch's rotation (patch -> world) after it is turned over: half a turn about the patch
    axis across gravity, so that it reads gravity with the opposite sign."""
    g = rotation[2]  # gravity's direction in the patch frame
    u = np.cross(g, np.eye(3)[int(np.argmin(np.abs(g)))])
    u /= np.linalg.norm(u)
    half_turn = 2 * np.outer(u, u) - np.eye(3)
    out: NDArray[np.float64] = rotation @ half_turn
    return out


def extra_latency_ns(faults: Sequence[FaultLike],
                     t_ns: NDArray[np.int64] | int) -> NDArray[np.int64] | int:
    """The link delay a ``drift`` fault adds to bytes generated at ``t_ns``, ns."""
    extra: NDArray[np.int64] | int = 0
    for f in faults:
        if f.kind == "drift":
            rate = _param(f, "ms_per_min", 3.0) * 1e6 / 60.0  # ns per s
            dt_s = np.maximum(np.asarray(t_ns, dtype=np.int64) - f.t_ns, 0) / 1e9
            add = np.rint(dt_s * rate).astype(np.int64)
            extra = extra + (int(add) if add.ndim == 0 else add)
    return extra
