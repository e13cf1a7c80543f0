"""Composition of a rig from a spec: the one place where the simulated rig is made and gets
its physics.

``daq`` itself never imports ``analysis``; this CLI module injects the head transmissibility of
the 4-DOF model (``analysis.model``) into the simulated world, and gives the rig the simulator
that opens its ``sim://`` ports.
"""

from __future__ import annotations

from daq.clock import Clock
from daq.rig import Rig, load_rig, parse_rig_spec
from daq.sim import Simulator, SimWorld
from daq.transports import Transport, open_transport


def make_rig(spec: str, clock: Clock, *, rate_hz: float = 1600.0,
             seed: int = 0) -> tuple[Rig, SimWorld | None]:
    """Open the rig named by ``spec`` (a rig TOML file, ``sim`` or ``sim:SEED``) and, for a
    simulated one, its world (the motor, the subject's posture, the truth to record)."""
    parsed = parse_rig_spec(spec)
    if not parsed.simulated:
        return load_rig(spec, clock), None
    from analysis.model import draw_subject, head_transmissibility, nominal_parameters

    seed_ = parsed.subject_seed
    params = nominal_parameters() if seed_ is None else draw_subject(seed_)
    world = SimWorld(clock, transmissibility=head_transmissibility(params), subject_seed=seed_,
                     rate_hz=rate_hz, seed=seed)
    world.describe_subject(params.as_dict())
    return load_rig(spec, clock, sim=Simulator(world), sim_rate_hz=world.rate_hz), world


def open_port(url: str, clock: Clock) -> Transport:
    """Open ``url`` for ``daq probe`` / ``daq config``; a ``sim://`` URL gets a simulated world
    of its own."""
    sim = Simulator(SimWorld(clock)) if url.startswith("sim://") else None
    return open_transport(url, clock, sim=sim)
