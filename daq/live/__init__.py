"""Live Rerun dashboard of a session: sinks, blueprint and the Bus subscriber."""

from __future__ import annotations

from daq.live.dashboard import CurvesByPosture, Dashboard, DashboardStats
from daq.live.hold import Estimator
from daq.live.sinks import OpenedSinks, SinkSpec, open_sinks

__all__ = [
           "CurvesByPosture",
           "Dashboard",
           "DashboardStats",
           "Estimator",
           "OpenedSinks",
           "SinkSpec",
           "open_sinks",
]
