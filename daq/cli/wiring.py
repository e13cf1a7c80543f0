"""Composition of a rig from a spec: the one place where the simulated rig gets its physics.

``daq`` itself never imports ``analysis``; this CLI module injects the head transmissibility of
the 4-DOF model (``analysis.model``) into the simulated world.
"""

from __future__ import annotations

from daq.clock import Clock
from daq.rig import Rig, load_rig
from daq.sim import SimWorld


def parse_sim_spec(spec: str) -> int | bool | None:
    """``sim`` -> None (nominal subject), ``sim:SEED`` -> SEED; anything else -> False."""
    if spec == "sim":
        return None
    if spec.startswith("sim:"):
        try:
            return int(spec[4:])
        except ValueError:
            return False
    return False


def make_rig(spec: str, clock: Clock, *, rate_hz: float = 1600.0, seed: int = 0) -> Rig:
    """Open the rig named by ``spec``: a rig TOML file, ``sim`` or ``sim:SEED``."""
    subject_seed = parse_sim_spec(spec)
    if subject_seed is False:
        return load_rig(spec, clock)
    from analysis.model import draw_subject, head_transmissibility, nominal_parameters

    params = nominal_parameters() if subject_seed is None else draw_subject(int(subject_seed))
    world = SimWorld(
        clock,
        transmissibility=head_transmissibility(params),
        subject_seed=None if subject_seed is None else int(subject_seed),
        rate_hz=rate_hz,
        seed=seed,
    )
    world.describe_subject(params.as_dict())
    return load_rig(spec, clock, world=world)
