"""`daq sim-device`: a simulated WT9011G4K on a pseudo-terminal, for serial tests and demos."""

from __future__ import annotations

import signal
import sys
from types import FrameType
from typing import Annotated, Any

import typer

from daq.cli_errors import fail
from daq.clock import SystemClock
from daq.stream import PLACEMENTS
from daq.wit.commands import BAUD_CODES

FAULT_HELP = (
    "Fault to inject: KIND, KIND@AT_S or KIND@AT_S:KEY=VALUE,... e.g. stall@5:duration_s=2, "
    "drop@1:frames=20, "
    "corrupt@2, disconnect@3, artefact@1. Repeatable."
)


def parse_fault(text: str) -> tuple[str, dict[str, Any]]:
    """``stall@5:duration_s=2`` -> (``stall``, {at_s: 5.0, duration_s: 2.0})."""
    from daq.sim.world import FAULT_KINDS

    head, _, opts = text.partition(":")
    kind, _, at = head.partition("@")
    if kind not in FAULT_KINDS:
        raise ValueError(f"unknown fault {kind!r}; choose from {', '.join(FAULT_KINDS)}")
    kw: dict[str, Any] = {}
    try:
        if at:
            kw["at_s"] = float(at)
        for item in filter(None, opts.split(",")):
            key, eq, value = item.partition("=")
            if not eq:
                raise ValueError(f"fault option {item!r} is not KEY=VALUE")
            kw[key] = int(value) if key == "frames" else float(value)
    except ValueError as exc:
        raise ValueError(f"bad fault {text!r}: {exc}") from None
    return kind, kw


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""

    @app.command("sim-device")
    def sim_device(
        placement: Annotated[str, typer.Option(
            help="Placement: " + ", ".join(PLACEMENTS))] = "seat",
        rate: Annotated[float, typer.Option(help="Output rate, Hz.")] = 1600.0,
        baud: Annotated[int, typer.Option(help="Device baud rate.")] = 921600,
        framing: Annotated[str, typer.Option(
            help="standard (11-byte) or packet (0x61).")] = "standard",
        rsw: Annotated[str, typer.Option(
            help="Content register RSW (0x0002: acc only).")] = "0x0002",
        frequency: Annotated[float, typer.Option(help="Exciter frequency, Hz (0: at rest).")] = 3.0,
        fault: Annotated[list[str] | None, typer.Option(help=FAULT_HELP)] = None,
        seed: Annotated[int, typer.Option(help="Seed of the simulated world.")] = 0,
    ) -> None:
        """Behave like a WT9011G4K on a new pseudo-terminal; its path is the first line out.

        At SIGTERM it stops streaming and prints a last line ``sent N frames (B bytes) since
        the host opened the port, L bytes lost``, then waits (up to 5 s) for the host to close
        the port, so a host can drain it and compare counts exactly.
        """
        if placement not in PLACEMENTS:
            raise fail(f"unknown placement {placement!r}; choose from {', '.join(PLACEMENTS)}")
        if baud not in BAUD_CODES:
            raise fail(f"unsupported baud {baud}; choose from {', '.join(map(str, BAUD_CODES))}")
        if not rate > 0:
            raise fail("rate must be positive")
        from daq.sim import SimDevice, SimWorld
        from daq.sim.pty import PtyDevice

        try:
            rsw_value = int(rsw, 0)
            faults = [parse_fault(f) for f in fault or []]
            world = SimWorld(SystemClock(), rate_hz=max(rate, 1600.0), seed=seed)
            device = SimDevice(world, placement, rate_hz=rate, baud=baud, framing=framing,
                               rsw=rsw_value)
        except ValueError as exc:
            raise fail(str(exc)) from None
        if frequency > 0:
            world.motor.set_frequency(frequency)
            world.motor.start()
        for kind, kw in faults:
            world.inject(kind, placement, **kw)
        server = PtyDevice(device)
        stopping = False

        def on_term(signum: int, frame: FrameType | None) -> None:
            nonlocal stopping
            stopping = True

        signal.signal(signal.SIGTERM, on_term)
        print(server.path, flush=True)
        try:
            server.serve(lambda: stopping)
        except KeyboardInterrupt:
            pass
        finally:
            disconnected = server.closed
            if not disconnected:
                frame_bytes = 20 if framing == "packet" else 11
                print(f"sent {server.sent_bytes // frame_bytes} frames ({server.sent_bytes} "
                      f"bytes) since the host opened the port, {server.lost_bytes} bytes lost",
                      flush=True)
                server.finish()
            server.close()
        if disconnected:
            print(f"{server.path}: disconnected (fault)", file=sys.stderr, flush=True)
