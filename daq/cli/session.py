"""`daq` commands on session files: info, recover, record."""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import Any

import typer

from daq.cli.errors import fail
from daq.session import Session, SessionFileError, SessionWriteError, SessionWriter, open_session
from daq.session.recover import recover as recover_file


def summarise(session: Session) -> dict[str, Any]:
    """The ``daq info`` summary of a session as plain json-able data (times in ns and s)."""
    t0 = session.start_ns or 0
    last_health = {item.placement: item for item in session.health}
    sensors = []
    for placement in session.placements:
        st = session.sensor_stats.get(placement)
        h = last_health.get(placement)
        sensors.append({
            "placement": placement,
            "configured_hz": h.configured_hz if h else None,
            "delivered_hz": round(st.delivered_hz, 3) if st else 0.0,
            "samples": st.samples if st else 0,
            "lost_samples": st.lost_samples if st else 0,
            "suspected_drops": h.suspected_drops if h else None,
            "checksum_errors": h.checksum_errors if h else None,
            "skipped_bytes": h.skipped_bytes if h else None,
            "connected": h.connected if h else None,
        })
    trials = [
        {
            "trial_id": r.trial_id,
            "posture": r.posture,
            "frequency_hz": r.frequency_hz,
            "repeat": r.repeat,
            "status": r.status,
            "reason": r.reason,
            "attempt": r.attempt,
            "start_ns": r.start_ns,
            "end_ns": r.end_ns,
            "start_s": round((r.start_ns - t0) / 1e9, 3),
            "end_s": round((r.end_ns - t0) / 1e9, 3),
            "hold_start_ns": r.hold_start_ns,
            "hold_end_ns": r.hold_end_ns,
        }
        for r in session.trials()
    ]
    protocol = {k: v for k, v in session.metadata.get("protocol", {}).items() if k != "text"}
    return {
        "file": session.path,
        "truncated": session.truncated,
        "damage": session.damage,
        "start_ns": session.start_ns,
        "end_ns": session.end_ns,
        "duration_s": round(session.duration_s, 3),
        "session": session.metadata.get("session", {}),
        "subject": session.metadata.get("subject", {}),
        "protocol": protocol,
        "sensors": sensors,
        "events": len(session.events),
        "trials": trials,
    }


def _text(info: dict[str, Any]) -> str:
    lines = [f"file      {info['file']}"]
    if info["truncated"]:
        lines.append(f"TRUNCATED {info['damage']}; readable up to the last complete chunk")
    else:
        lines.append("complete  yes")
    lines.append(f"duration  {info['duration_s']:.1f} s")
    for key in ("session", "subject", "protocol"):
        rec = info[key]
        lines.append(f"{key:<9} " + (", ".join(f"{k}={v}" for k, v in rec.items()) or "-"))
    lines.append("sensors")
    for s in info["sensors"]:
        lines.append(
            f"  {s['placement']:<9} {s['delivered_hz']:8.1f} Hz delivered"
            f" (configured {s['configured_hz']}), {s['samples']} samples,"
            f" {s['lost_samples']} lost, {s['checksum_errors']} checksum errors"
        )
    counts: dict[str, int] = {}
    for t in info["trials"]:
        counts[t["status"]] = counts.get(t["status"], 0) + 1
    summary = ", ".join(f"{n} {k}" for k, n in sorted(counts.items())) or "none"
    lines.append(f"trials    {len(info['trials'])} ({summary})")
    for t in info["trials"]:
        reason = f"  {t['reason']}" if t["reason"] else ""
        lines.append(
            f"  {t['trial_id']:<16} {t['posture']!s:<6} {t['frequency_hz']!s:>5} Hz"
            f" rep {t['repeat']!s:<2} {t['status']:<9}"
            f" {t['start_s']:9.1f}-{t['end_s']:.1f} s{reason}"
        )
    return "\n".join(lines)


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""

    @app.command()
    def info(
        file: Path = typer.Argument(..., help="session file (.mcap)"),
        format: str = typer.Option("text", "--format", help="text or json"),
    ) -> None:
        """Summarise a session file: subject, protocol, sensors, trials (works on cut files)."""
        if format not in ("text", "json"):
            raise fail(f"--format must be text or json, not {format!r}")
        try:
            session = open_session(file)
        except SessionFileError as exc:
            raise fail(str(exc)) from None
        summary = summarise(session)
        typer.echo(json.dumps(summary, indent=2) if format == "json" else _text(summary))

    @app.command()
    def recover(
        damaged: Path = typer.Argument(..., help="damaged or cut session file"),
        out: Path = typer.Option(..., "--out", help="where to write the complete file"),
    ) -> None:
        """Rewrite a damaged session file as a complete one (everything readable is kept)."""
        try:
            result = recover_file(damaged, out)
        except (SessionFileError, SessionWriteError, ValueError) as exc:
            raise fail(str(exc)) from None
        state = f"was cut short ({result.damage})" if result.was_truncated else "was complete"
        span = 0.0
        if result.start_ns is not None and result.end_ns is not None:
            span = (result.end_ns - result.start_ns) / 1e9
        typer.echo(f"{damaged} {state}; wrote {out}: {result.messages} messages, {span:.1f} s")

    @app.command()
    def record(
        rig: str = typer.Argument(..., help="rig TOML file, sim or sim:SEED"),
        out: Path = typer.Option(..., "--out", help="session file to write (.mcap)"),
        duration: float | None = typer.Option(None, "--duration", help="seconds; default: Ctrl-C"),
        fast: bool = typer.Option(False, "--fast", help="simulated clock, as fast as possible"),
    ) -> None:
        """Record a rig to a session file without a protocol."""
        if duration is not None and duration <= 0:
            raise fail("--duration must be positive")
        if fast and not rig.startswith("sim"):
            raise fail("--fast needs a simulated rig (sim or sim:SEED)")
        if fast and duration is None:
            raise fail("--fast needs --duration (a simulated clock never reaches a Ctrl-C)")
        _record(rig, out, duration, fast)


def _record(spec: str, out: Path, duration: float | None, fast: bool) -> None:
    import datetime
    import platform

    from daq.cli.wiring import make_rig
    from daq.clock import Clock, SimulatedClock, SystemClock
    from daq.stream import Event, Health

    clock: Clock = SimulatedClock() if fast else SystemClock()
    try:
        rig = make_rig(spec, clock)
    except (OSError, ValueError, KeyError) as exc:
        raise fail(f"cannot open rig {spec!r}: {exc}") from None
    try:
        out.parent.mkdir(parents=True, exist_ok=True)  # as `daq run --out` does
        writer = SessionWriter(out)
    except OSError as exc:
        rig.close()
        raise fail(f"cannot create {out}: {exc.strerror or exc}") from None
    except SessionWriteError as exc:
        rig.close()
        raise fail(str(exc)) from None
    stop = {"now": False}

    def on_sigint(_sig: int, _frame: object) -> None:
        stop["now"] = True

    previous = signal.signal(signal.SIGINT, on_sigint)
    start = clock.now_ns()
    try:
        wall = datetime.datetime.now(datetime.UTC).isoformat()
        writer.add_metadata("session", {"kind": "record", "start_wall_time": wall})
        writer.add_metadata("rig", {"spec": spec, **rig.metadata()})
        writer.add_metadata("software", {"program": "daq record",
                                         "python": platform.python_version()})
        world = getattr(rig, "world", None)
        if world is not None and hasattr(world, "truth"):
            writer.add_metadata("simulation", world.truth())
        writer(Event(start, "session_start", message="record without a protocol"))
        next_health = start + 1_000_000_000
        end = None if duration is None else start + round(duration * 1e9)
        while not stop["now"] and (end is None or clock.now_ns() < end):
            for item in rig.poll():
                writer(item)
            now = clock.now_ns()
            if now >= next_health:
                health = rig.health()
                for h in health if isinstance(health, list | tuple) else [health]:
                    if isinstance(h, Health):
                        writer(h)
                next_health += 1_000_000_000
            clock.sleep(0.02)
        writer(Event(clock.now_ns(), "session_end",
                     message="interrupted" if stop["now"] else "duration reached"))
        writer.close()
    except SessionWriteError as exc:
        writer.close()
        raise fail(str(exc)) from None
    finally:
        signal.signal(signal.SIGINT, previous)
        rig.close()
    typer.echo(f"recorded {(clock.now_ns() - start) / 1e9:.1f} s to {out}")
