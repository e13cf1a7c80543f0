"""The simulated rig: physics (``SimWorld``) and simulated WT9011G4K devices (``SimDevice``)."""

from daq.sim.device import SimDevice, device_for
from daq.sim.world import DEFAULT_BANDWIDTH_HZ, Exciter, Fault, SimWorld

__all__ = ["DEFAULT_BANDWIDTH_HZ", "Exciter", "Fault", "SimDevice", "SimWorld", "device_for"]
