"""Live Rerun dashboard of a session: sinks, blueprint and the Bus subscriber."""

from __future__ import annotations

from daq.live.dashboard import Dashboard, DashboardStats, Estimator, ModelCurves
from daq.live.sinks import OpenedSinks, SinkSpec, open_sinks

__all__ = ["Dashboard", "DashboardStats", "Estimator", "ModelCurves", "OpenedSinks", "SinkSpec",
           "open_sinks"]
