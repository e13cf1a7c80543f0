"""Live Rerun dashboard of a session: sinks, blueprint and the Bus subscriber."""

from __future__ import annotations

from daq.live.dashboard import CurvesByPosture, Dashboard, DashboardStats, Estimator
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
