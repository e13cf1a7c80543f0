"""Exciters: what drives the plate. A manual one (the operator sets the motor) or the
simulated world's.

The runner always measures the drive on the plate ("frequency lock"), whichever exciter it is,
so a manual exciter set to the wrong speed is caught before the hold.
"""

from __future__ import annotations

from typing import Protocol


class Exciter(Protocol):
    """The plate drive as the runner sees it."""

    #: True when a person must set the motor: the runner asks the operator to confirm.
    manual: bool

    def set_frequency(self, hz: float) -> None:
        """Set (or ask for) the drive frequency, Hz."""
        ...

    def start(self) -> None:
        """Start the vibration."""
        ...

    def stop(self) -> None:
        """Stop the vibration at once."""
        ...


class ManualExciter:
    """A motor the operator sets by hand: the runner tells them the speed and waits for 'y'."""

    manual = True

    def __init__(self) -> None:
        self.frequency_hz = 0.0
        self.running = False

    def set_frequency(self, hz: float) -> None:
        """Remember the frequency the operator is asked to set, Hz."""
        self.frequency_hz = float(hz)

    def start(self) -> None:
        """The operator has started the motor (confirmed by them)."""
        self.running = True

    def stop(self) -> None:
        """The operator is told to stop the motor; nothing to drive here."""
        self.running = False


class _Motor(Protocol):
    """The simulated plate's motor (``daq.sim.Motor``), seen from here without importing it."""

    def set_frequency(self, hz: float) -> None: ...
    def start(self) -> None: ...
    def stop(self) -> None: ...


class SimExciter:
    """Adapter for the simulated world's motor (``SimWorld.motor``)."""

    manual = False

    def __init__(self, motor: _Motor) -> None:
        self._ex = motor

    def set_frequency(self, hz: float) -> None:
        """Set the simulated motor's frequency, Hz."""
        self._ex.set_frequency(float(hz))

    def start(self) -> None:
        """Start the simulated plate."""
        self._ex.start()

    def stop(self) -> None:
        """Stop the simulated plate."""
        self._ex.stop()
