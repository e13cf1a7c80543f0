"""The ``--live*`` options shared by ``daq run`` and ``daq stream``, and the dashboard they open.

Use in a command::

    def run(..., live: LiveFlag = False, live_connect: LiveConnect = None,
            live_web: LiveWeb = False, live_save: LiveSave = None,
            live_memory: LiveMemory = "2GiB") -> None:
        opts = LiveOptions(live, live_connect, live_web, live_save, live_memory)
        opts.check()                       # bad input -> exit 2, before anything starts
        dash = open_dashboard(opts, recording_name=..., postures=...)
        if dash is not None:
            bus.subscribe(dash, name="live dashboard")
        ...
        if dash is not None:
            dash.close()

This module is part of a composition root, so it may wire ``analysis`` (the lock-in estimator,
the model curves) into the dashboard; ``daq.live`` itself never imports ``analysis``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

if TYPE_CHECKING:  # numpy and rerun are loaded by the commands that use them (not by --help)
    import numpy as np
    from numpy.typing import NDArray

    from daq.live import CurvesByPosture, Dashboard, Estimator, SinkSpec
    from daq.live.card import PlannedTrial

LiveFlag = Annotated[bool, typer.Option(
    "--live", help="Spawn the Rerun viewer and stream the session to it.")]
LiveConnect = Annotated[str | None, typer.Option(
    "--live-connect", metavar="URL",
    help="Stream to a running Rerun viewer, e.g. rerun+http://127.0.0.1:9876/proxy.")]
LiveWeb = Annotated[bool, typer.Option(
    "--live-web", help="Serve the Rerun web viewer on 127.0.0.1 and print its address.")]
LiveSave = Annotated[Path | None, typer.Option(
    "--live-save", metavar="FILE.rrd", help="Also write the live stream to this .rrd file.")]
LiveMemory = Annotated[str, typer.Option(
    "--live-memory-limit", metavar="SIZE",
    help="Viewer memory limit (e.g. 2GiB or 25%); the oldest data is dropped beyond it.")]


@dataclass(frozen=True)
class LiveOptions:
    """The ``--live*`` options of one command."""

    live: bool = False
    connect: str | None = None
    web: bool = False
    save: Path | None = None
    memory_limit: str = "2GiB"

    @property
    def enabled(self) -> bool:
        """True when any live sink was asked for."""
        return self.live or self.web or self.connect is not None or self.save is not None

    def check(self) -> None:
        """Reject bad option values with a one-line message (typer exits with code 2)."""
        if self.connect is not None:
            from daq.live.sinks import parse_grpc_url

            try:
                parse_grpc_url(self.connect)
            except ValueError as exc:
                raise typer.BadParameter(str(exc), param_hint="--live-connect") from None
        if self.save is not None:
            if self.save.suffix != ".rrd":
                raise typer.BadParameter(f"{self.save} must end in .rrd", param_hint="--live-save")
            if self.save.is_dir():
                raise typer.BadParameter(f"{self.save} is a directory", param_hint="--live-save")
        limit = self.memory_limit.strip()
        if not limit or not limit[0].isdigit():
            raise typer.BadParameter(f"{self.memory_limit!r} is not a size like 2GiB or 25%",
                                     param_hint="--live-memory-limit")

    def sink_spec(self) -> SinkSpec:
        """The sinks these options ask for."""
        from daq.live import SinkSpec

        return SinkSpec(spawn=self.live, connect_url=self.connect, web=self.web,
                        save_path=self.save, memory_limit=self.memory_limit)


def lockin_estimator() -> Estimator:
    """``estimate(seat, head, t_s, f_hz) -> complex``: head/seat lock-in ratio at ``f_hz``."""
    from daq.dsp.signals import lockin_complex

    def estimate(seat: NDArray[np.float64], head: NDArray[np.float64], t_s: NDArray[np.float64],
                 f_hz: float) -> complex:
        s = lockin_complex(seat, t_s, f_hz)
        return complex(lockin_complex(head, t_s, f_hz) / s) if abs(s) > 0 else complex("nan")

    return estimate


def model_curves(
    transmissibility: Callable[[str, NDArray[np.float64]], NDArray[np.complex128]],
    postures: Iterable[str],
    freqs_hz: Sequence[float] | NDArray[np.float64] | None = None,
) -> CurvesByPosture:
    """posture -> (freqs_hz, |STHT|) from a model ``transmissibility(posture, freqs_hz)``."""
    import numpy as np

    # fine enough to draw the model as a smooth line over the protocol's band, and beyond it
    grid = freqs_hz if freqs_hz is not None else np.arange(0.25, 6.001, 0.05)
    f = np.asarray(grid, dtype=np.float64)
    return {p: (f, np.abs(transmissibility(p, f))) for p in postures}


def nominal_model_curves(postures: Iterable[str]) -> CurvesByPosture:
    """Model curves of the nominal subject (``analysis.model``), or {} if it is unavailable."""
    try:
        from analysis.model import head_transmissibility, nominal_parameters
    except ImportError:
        return {}
    return model_curves(head_transmissibility(nominal_parameters()), postures)


def planned_trials(plan: Any) -> list[PlannedTrial]:
    """A protocol plan (``protocols.definition.Plan``) as the dashboard counts it."""
    from daq.live.card import PlannedTrial

    return [PlannedTrial(t.trial_id, t.posture, float(t.frequency_hz), float(t.hold_s),
                         float(t.rest_s), t.status == "planned") for t in plan.trials]


def open_dashboard(
    opts: LiveOptions,
    *,
    application_id: str = "wbv-daq",
    recording_name: str | None = None,
    postures: Sequence[str] = (),
    estimate: Estimator | None = None,
    curves: CurvesByPosture | None = None,
    echo: Callable[[str], Any] = typer.echo,
    t0_ns: int = 0,
    plan: Sequence[PlannedTrial] = (),
    done: Iterable[str] = (),
) -> Dashboard | None:
    """Open the sinks ``opts`` asks for and a dashboard logging to them; None if none.

    ``estimate`` defaults to the lock-in ratio and ``curves`` to the nominal model's. Sinks
    that cannot be reached are reported with ``echo`` and left out: the session goes on.
    ``t0_ns``: the clock time at the session's start, zero on the dashboard's timeline.
    ``plan``: the session's whole plan in order, and ``done`` the trials of it a resumed
    session already holds (the trial card counts "trial N of M" and the time left from them).
    """
    if not opts.enabled:
        return None
    import rerun as rr

    from daq.live import Dashboard, open_sinks
    from daq.live.card import Progress
    from daq.live.sinks import LinkProbe, archive_recording

    opened = open_sinks(opts.sink_spec())
    for msg in opened.warnings:
        echo(f"warning: {msg}")
    if not opened.sinks:
        return None
    viewers = [s for s in opened.sinks if s is not opened.file_sink]
    try:
        # Viewers get small batches (a smooth scrolling plot); the file its own stream of the
        # same recording in large chunks, which keeps it several times smaller.
        rec = rr.RecordingStream(application_id) if viewers else None
        archive = None
        if opened.file_sink is not None:
            archive = archive_recording(
                application_id, rec.get_recording_id() if rec is not None else None)
        for stream, sinks in ((rec, viewers), (archive, [opened.file_sink])):
            if stream is not None:
                stream.set_sinks(*sinks)
                if recording_name:
                    stream.send_recording_name(recording_name)
    except Exception as exc:  # the session must start even if rerun cannot
        echo(f"warning: live dashboard not started: {exc}")
        opened.close()
        return None
    if opened.web_url is not None:
        echo(f"live web viewer: {opened.web_url}")
    probe = LinkProbe(rec).start() if rec is not None else None

    def close() -> None:
        if probe is not None:
            probe.stop()
        opened.close()

    postures = list(dict.fromkeys([*postures, *(t.posture for t in plan)]))
    dash = Dashboard(
        rec,
        archive=archive,
        estimate=estimate if estimate is not None else lockin_estimator(),
        model_curves=curves if curves is not None else nominal_model_curves(postures),
        postures=postures,
        progress=Progress(plan, done),
        on_close=close,
        viewer_lost=lambda: opened.lost,
        link_lag=(lambda: probe.lag_s) if probe is not None else None,
        stop_when_lost=opened.viewers_only,
        t0_ns=t0_ns,
    )
    opened.watch()
    for msg in dash.warnings:
        echo(f"warning: {msg}")
    return dash


def register(app: typer.Typer) -> None:
    """No command of its own: ``daq run`` and ``daq stream`` take the ``--live*`` options."""
