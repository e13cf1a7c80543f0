"""`daq` commands for devices: ports, probe, config, stream."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from daq.cli.live import (
    LiveConnect,
    LiveFlag,
    LiveMemory,
    LiveOptions,
    LiveSave,
    LiveWeb,
    open_dashboard,
)
from daq.cli_errors import fail
from daq.clock import Clock, SimulatedClock, SystemClock
from daq.transports import TransportError
from daq.wit import commands as cmd

if TYPE_CHECKING:  # numpy-backed: loaded by the commands that use them, not by --help
    from rich.table import Table

    from daq.sensor import Sensor
    from daq.stream import Health


def _clock(fast: bool) -> Clock:
    return SimulatedClock() if fast else SystemClock()


def _parse_content(text: str) -> int:
    try:
        return int(text, 0)
    except ValueError:
        return cmd.content_rsw(*[t.strip() for t in text.split(",") if t.strip()])


def _health_table(sensors: dict[str, Sensor], health: list[Health]) -> Table:
    from rich.table import Table

    table = Table(title="sensor health")
    for col in ("sensor", "link", "Hz got/set", "bad sums", "drops",
                "last ax ay az (g)", "gravity", "warning"):
        table.add_column(col, no_wrap=col != "warning")
    for h in health:
        s = sensors[h.placement]
        v = s.last_values
        last = " ".join(f"{v.get(a, math.nan):+.3f}" for a in ("ax", "ay", "az"))
        table.add_row(
            h.placement,
            "up" if h.connected else "DOWN",
            f"{h.delivered_hz:.0f}/{h.configured_hz:g}",
            str(h.checksum_errors),
            str(h.suspected_drops),
            last,
            s.gravity,
            h.message or "ok",
        )
    return table


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""

    @app.command("ports")
    def ports(
        ble: Annotated[bool, typer.Option(
            "--ble", help="Also scan for Bluetooth LE devices.")] = False,
        scan_s: Annotated[float, typer.Option(help="BLE scan time, s.")] = 5.0,
    ) -> None:
        """List serial ports (stable /dev/serial/by-id names first) and, with --ble, BLE devices."""
        from pathlib import Path

        from serial.tools import list_ports

        by_id = {}
        for link in sorted(Path("/dev/serial/by-id").glob("*")):
            by_id[str(link.resolve())] = str(link)
        found = list(list_ports.comports())
        if not found:
            typer.echo("no serial ports found")
        for p in found:
            stable = by_id.get(p.device, "")
            name = f"serial://{stable or p.device}"
            typer.echo(f"{name}  {p.description or ''}  {p.hwid or ''}".rstrip())
        if not ble:
            return
        try:
            import asyncio

            from bleak import BleakScanner

            devices = asyncio.run(BleakScanner.discover(timeout=scan_s, return_adv=True))
        except Exception as exc:
            raise fail(f"BLE scan failed: {exc} (is there a Bluetooth adapter?)", 1) from None
        names: dict[str, int] = {}
        for dev, _adv in devices.values():
            names[dev.name or ""] = names.get(dev.name or "", 0) + 1
        for dev, adv in devices.values():
            twin = "  (same name as another: tell them apart by address)" if names[
                dev.name or ""] > 1 else ""
            typer.echo(f"ble://{dev.address}  {dev.name or '?'}  rssi {adv.rssi} dBm{twin}")

    @app.command("probe")
    def probe_cmd(
        url: Annotated[str, typer.Argument(help="serial:///dev/ttyUSB0, ble://ADDR, sim://seat")],
        seconds: Annotated[float, typer.Option(
            help="How long to measure the delivered rate, s.")] = 3.0,
        fast: Annotated[bool, typer.Option(help="Simulated clock (for sim:// and tests).")] = False,
    ) -> None:
        """Find baud and framing, read rate/bandwidth/version/device id, measure the rate."""
        from daq.cli.wiring import open_port
        from daq.wit.device import probe

        clock = _clock(fast)
        try:
            transport = open_port(url, clock)
        except TransportError as exc:
            raise fail(str(exc)) from None
        try:
            res = probe(transport, clock, seconds)
        except TransportError as exc:
            raise fail(str(exc)) from None
        finally:
            transport.close()
        typer.echo(f"device:    {url}")
        typer.echo(f"baud:      {res.baud or 'unknown'}")
        typer.echo(f"framing:   {res.framing or 'unknown'}")
        for name, value in res.registers.items():
            typer.echo(f"{name + ':':<19}{value}")
        conf = (f"{res.configured_hz:g} Hz" if res.configured_hz else
                "code outside the documented table (internal rate?): trust the delivered rate")
        typer.echo(f"configured rate: {conf}")
        typer.echo(f"delivered rate:  {res.delivered_hz:.1f} Hz")
        if res.problems:
            for p in res.problems:
                typer.echo(f"PROBLEM: {p}")
            raise typer.Exit(1)
        typer.echo(f"verdict: OK, {res.framing} frames at {res.baud} baud, "
                   f"{res.delivered_hz:.0f} Hz delivered")

    @app.command("config")
    def config_cmd(
        url: Annotated[str, typer.Argument(help="serial:///dev/ttyUSB0?baud=921600 or sim://seat")],
        rate: Annotated[float | None, typer.Option(help="Output rate, Hz (RRATE table).")] = None,
        baud: Annotated[int | None, typer.Option(help="New baud rate.")] = None,
        bandwidth: Annotated[int | None, typer.Option(help="Filter bandwidth, Hz.")] = None,
        content: Annotated[str | None, typer.Option(
            help="Content: names (acc,gyro,angle) or an RSW mask (0x0E).")] = None,
        calibrate: Annotated[bool, typer.Option(
            help="Accelerometer calibration: hold still 5 s.")] = False,
        fast: Annotated[bool, typer.Option(help="Simulated clock (for sim:// and tests).")] = False,
    ) -> None:
        """Write settings, save, and verify each by reading it back."""
        try:
            rsw = _parse_content(content) if content is not None else None
            if rate is not None:
                cmd.set_rate(rate)
            if baud is not None:
                cmd.set_baud(baud)
            if bandwidth is not None:
                cmd.set_bandwidth(bandwidth)
            if rsw is not None:
                cmd.set_content(rsw)
        except ValueError as exc:
            raise fail(str(exc)) from None
        if rate is None and baud is None and bandwidth is None and rsw is None and not calibrate:
            raise fail("nothing to do: give --rate, --baud, --bandwidth, --content or --calibrate")
        from daq.cli.wiring import open_port
        from daq.wit.device import TransportPort, WitDevice

        clock = _clock(fast)
        try:
            transport = open_port(url, clock)
        except TransportError as exc:
            raise fail(str(exc)) from None
        try:
            device = WitDevice(TransportPort(transport, clock))
            checks = device.configure(rate_hz=rate, baud=baud, bandwidth_hz=bandwidth, rsw=rsw,
                                      calibrate_s=5.0 if calibrate else None)
        except TransportError as exc:
            raise fail(str(exc), 1) from None
        finally:
            transport.close()
        bad = 0
        for c in checks:
            got = "no answer" if c.read_back is None else f"0x{c.read_back:04X}"
            status = "ok" if c.ok else "NOT SAVED"
            bad += not c.ok
            typer.echo(f"{c.name:<10} wrote 0x{c.wanted:04X}  read back {got:<9}  {status}")
        if calibrate:
            typer.echo("calibration: done (saved)")
        if bad:
            raise fail(
                f"{bad} setting(s) did not stick: unlock window missed, wrong baud, or the part "
                "does not support the value. Power-cycle and run `daq probe`", 1)
        if baud is not None:
            base = url.split("?")[0]
            typer.echo(f"saved; from now on use {base}?baud={baud}")
        else:
            typer.echo("saved and verified")

    @app.command("stream")
    def stream_cmd(
        rig: Annotated[str, typer.Argument(help="Rig file (TOML), sim or sim:SEED.")] = "sim",
        duration: Annotated[float | None, typer.Option(
            help="Stop after this many seconds.")] = None,
        fast: Annotated[bool, typer.Option(help="Simulated clock, as fast as possible.")] = False,
        live_flag: LiveFlag = False,
        live_connect: LiveConnect = None,
        live_web: LiveWeb = False,
        live_save: LiveSave = None,
        live_memory: LiveMemory = "2GiB",
    ) -> None:
        """Live health of every sensor: rates, errors, drops, last values, gravity."""
        from rich.console import Console
        from rich.live import Live

        from daq.cli.wiring import make_rig
        from daq.rig import RigError

        live_opts = LiveOptions(live_flag, live_connect, live_web, live_save, live_memory)
        live_opts.check()
        clock = _clock(fast)
        try:
            the_rig, _world = make_rig(rig, clock)
        except RigError as exc:
            raise fail(str(exc)) from None
        # no protocol: the dashboard shows signals and health only
        dash = open_dashboard(live_opts, recording_name=f"stream-{Path(rig).stem}",
                              t0_ns=clock.now_ns())
        console = Console()
        live = console.is_terminal and not fast
        if not console.is_terminal:
            console = Console(width=160)
        start = clock.now_ns()
        next_report = start + 1_000_000_000
        health = the_rig.health()
        try:
            with Live(_health_table(the_rig.sensors, health), console=console,
                      auto_refresh=False, transient=False) if live else _Nothing() as view:
                while duration is None or clock.now_ns() - start < duration * 1e9:
                    items = the_rig.poll(0.05)
                    if dash is not None:
                        for item in items:
                            dash(item)
                    if clock.now_ns() >= next_report:
                        next_report += 1_000_000_000
                        health = the_rig.health()
                        if dash is not None:
                            for h in health:
                                dash(h)
                        if view is not None:
                            view.update(_health_table(the_rig.sensors, health), refresh=True)
        except KeyboardInterrupt:
            pass
        finally:
            health = the_rig.health() if clock.now_ns() > start else health
            if dash is not None:
                for item in the_rig.flush():
                    dash(item)
                for h in health:
                    dash(h)
                dash.close()
            the_rig.close()
        if not live:
            console.print(_health_table(the_rig.sensors, health))
        for h in health:
            if h.message:
                typer.echo(f"WARNING {h.placement}: {h.message}")


class _Nothing:
    """Stands in for ``rich.live.Live`` when output is not a terminal."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None

