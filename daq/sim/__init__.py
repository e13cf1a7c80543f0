"""The simulated rig: physics (``SimWorld``), simulated WT9011G4K devices (``SimDevice``) and
the ``Simulator`` that owns them and opens their ``sim://`` ports."""

from daq.sim.device import SimDevice
from daq.sim.motor import Motor
from daq.sim.transport import SimTransport, Simulator
from daq.sim.world import DEFAULT_BANDWIDTH_HZ, InjectedFault, SimWorld

__all__ = ["DEFAULT_BANDWIDTH_HZ", "InjectedFault", "Motor", "SimDevice", "SimTransport",
           "SimWorld", "Simulator"]
