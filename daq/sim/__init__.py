"""The simulated rig: physics (``SimWorld``) and simulated WT9011G4K devices (``SimDevice``)."""

from daq.sim.device import SimDevice, device_for
from daq.sim.world import Exciter, Fault, SimWorld

__all__ = ["Exciter", "Fault", "SimDevice", "SimWorld", "device_for"]
