"""`daq` commands on session files: info, recover, record."""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from daq.cli_errors import check_new_file, fail

if TYPE_CHECKING:
    from daq.session import Session


def summarise(session: Session) -> dict[str, Any]:
    """The ``daq info`` summary of a session as plain json-able data (times in ns and s)."""
    t0 = session.start_ns or 0
    last_health = session.last_health()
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
            "damaged_samples": st.damaged_samples if st else 0,
            "not_copied_samples": st.not_copied_samples if st else 0,
            "suspected_drops": h.suspected_drops if h else None,
            "checksum_errors": h.checksum_errors if h else None,
            "skipped_bytes": h.skipped_bytes if h else None,
            "connected": h.connected if h else None,
        })

    def s_(t: int | None) -> float | None:
        return None if t is None else round((t - t0) / 1e9, 3)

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
            "start_s": s_(r.start_ns),
            "end_s": s_(r.end_ns),
            "hold_start_ns": r.hold_start_ns,
            "hold_end_ns": r.hold_end_ns,
            **({"damage": r.extra["damage"]} if "damage" in r.extra else {}),
        }
        for r in session.trials()
    ]
    protocol = {k: v for k, v in session.metadata.get("protocol", {}).items() if k != "text"}
    return {
        "file": session.path,
        "truncated": session.truncated,
        "damaged": session.damaged,
        "damage": session.damage,
        "checks": session.notes,
        "start_ns": session.start_ns,
        "end_ns": session.end_ns,
        "duration_s": round(session.duration_s, 3),
        "session": session.metadata.get("session", {}),
        "subject": session.metadata.get("subject", {}),
        "protocol": protocol,
        **({k: session.metadata[k] for k in ("resume", "recovered") if k in session.metadata}),
        "sensors": sensors,
        "events": len(session.events),
        "damages": [{"start_byte": d.start, "end_byte": d.end, "what": d.what,
                     "topics": list(d.topics),
                     "from_s": s_(d.span_ns[0]) if d.span_ns else None,
                     "to_s": s_(d.span_ns[1]) if d.span_ns else None}
                    for d in session.damages],
        "losses": [{"topic": x.topic, "messages": x.messages, "samples": x.samples,
                    "after_s": s_(x.after_ns), "before_s": s_(x.before_ns)}
                   for x in session.losses],
        "trials": trials,
    }


def loss_lines(session: Session) -> list[str]:
    """What a damaged file lost, one line per damaged part and per topic (for the terminal)."""
    t0 = session.start_ns or 0
    lines = [f"damage    {d.describe(t0)}" for d in session.damages]
    for x in session.losses:
        a = "the start" if x.after_ns is None else f"{(x.after_ns - t0) / 1e9:.1f} s"
        b = "the end" if x.before_ns is None else f"{(x.before_ns - t0) / 1e9:.1f} s"
        what = f"{x.samples} samples in {x.messages} batches" if x.samples else \
            f"{x.messages} messages"
        lines.append(f"lost      {x.topic}: {what} between {a} and {b}")
    return lines


def _text(info: dict[str, Any], session: Session) -> str:
    lines = [f"file      {info['file']}"]
    if info["damaged"]:
        n = len(info["damages"])
        lines.append(f"DAMAGED   {n} damaged part{'s' if n > 1 else ''} skipped; everything "
                     "else is read (see damage, lost, trials)")
    if info["truncated"]:
        cut = next((c for c in info["checks"] if c.startswith("cut short")), "cut short")
        lines.append(f"TRUNCATED {cut.removeprefix('cut short: ')}")
    if not info["damaged"] and not info["truncated"]:
        lines.append("complete  yes")
    lines += [f"checked   {c}" for c in info["checks"] if not c.startswith("cut short")]
    lines.append(f"duration  {info['duration_s']:.1f} s")
    for key in ("session", "subject", "protocol", "resume", "recovered"):
        if key not in info:
            continue
        rec = info[key]
        lines.append(f"{key:<9} " + (", ".join(f"{k}={v}" for k, v in rec.items()
                                                if k not in ("windows_ns", "losses")) or "-"))
    lines.append("sensors")
    for s in info["sensors"]:
        extra = ""
        if s["damaged_samples"]:
            extra += f", {s['damaged_samples']} in damaged parts"
        if s["not_copied_samples"]:
            extra += f", {s['not_copied_samples']} in rests not copied by the resume"
        lines.append(
            f"  {s['placement']:<9} {s['delivered_hz']:8.1f} Hz delivered"
            f" (configured {s['configured_hz']}), {s['samples']} samples,"
            f" {s['lost_samples']} lost, {s['checksum_errors']} checksum errors{extra}"
        )
    lines += loss_lines(session)
    counts: dict[str, int] = {}
    for t in info["trials"]:
        counts[t["status"]] = counts.get(t["status"], 0) + 1
    summary = ", ".join(f"{n} {k}" for k, n in sorted(counts.items())) or "none"
    lines.append(f"trials    {len(info['trials'])} ({summary})")
    for t in info["trials"]:
        reason = f"  {t['reason']}" if t["reason"] else ""
        if "damage" in t:
            reason += f"  (kept: {t['damage']})"
        lines.append(
            f"  {t['trial_id']:<16} {t['posture']!s:<6} {t['frequency_hz']!s:>5} Hz"
            f" rep {t['repeat']!s:<2} {t['status']:<9}"
            f" {t['start_s']:9.1f}-{t['end_s']:.1f} s{reason}"
        )
    return "\n".join(lines)


def open_or_fail(path: Path, option: str = "") -> Session:
    """Open a session file, or fail with one line naming the option."""
    from daq.session import SessionFileError, open_session

    if path.is_dir():
        raise fail(f"{option + ': ' if option else ''}{path} is a folder, not a session file")
    if not path.exists():
        raise fail(f"{option + ': ' if option else ''}{path}: no such file")
    try:
        return open_session(path)
    except SessionFileError as exc:
        raise fail(f"{option + ': ' if option else ''}{exc}") from None


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""

    @app.command()
    def info(
        file: Annotated[Path, typer.Argument(help="session file (.mcap)")],
        format: Annotated[str, typer.Option("--format", help="text or json")] = "text",
    ) -> None:
        """Summarise a session file: subject, protocol, sensors, trials, and what a damaged or
        cut file lost (every chunk is checked)."""
        if format not in ("text", "json"):
            raise fail(f"--format must be text or json, not {format!r}")
        session = open_or_fail(file)
        summary = summarise(session)
        typer.echo(json.dumps(summary, indent=2) if format == "json"
                   else _text(summary, session))

    @app.command()
    def recover(
        damaged: Annotated[Path, typer.Argument(help="damaged or cut session file")],
        out: Annotated[Path, typer.Option("--out", help="where to write the complete file")],
        force: Annotated[bool, typer.Option("--force", help="replace --out if it exists")] = False,
    ) -> None:
        """Copy everything readable of a damaged session file into a complete one (checked
        against what was read before it is moved into place; the damaged file is kept)."""
        from daq.session import SessionFileError, SessionWriteError
        from daq.session.recover import CopyCheckError
        from daq.session.recover import recover as recover_file

        open_or_fail(damaged)  # the same checks and messages as every command
        check_new_file(out, "--out", force=force)
        try:
            result = recover_file(damaged, out, force=force)
        except (SessionFileError, FileExistsError, ValueError) as exc:
            raise fail(str(exc)) from None
        except (CopyCheckError, SessionWriteError) as exc:
            raise fail(str(exc), code=1) from None
        if result.damages:
            state = f"was damaged ({len(result.damages)} parts skipped)"
        elif result.was_truncated:
            state = "was cut short"
        else:
            state = "was complete"
        span = 0.0
        if result.start_ns is not None and result.end_ns is not None:
            span = (result.end_ns - result.start_ns) / 1e9
        typer.echo(f"{damaged} {state}; wrote {out}: {result.messages} messages, {span:.1f} s, "
                   f"{result.trials} completed trials (checked against what was read)")
        for x in result.losses:
            what = f"{x.samples} samples" if x.samples else f"{x.messages} messages"
            typer.echo(f"  lost in the damaged parts: {x.topic}: {what}")
        for r in result.restored:
            typer.echo(f"  restored {r}")
        typer.echo(f"{damaged} is unchanged")

    @app.command()
    def record(
        rig: Annotated[str, typer.Argument(help="rig TOML file, sim or sim:SEED")],
        out: Annotated[Path, typer.Option("--out", help="session file to write (.mcap)")],
        duration: Annotated[float | None, typer.Option(
            "--duration", help="seconds; default: Ctrl-C")] = None,
        fast: Annotated[bool, typer.Option(
            "--fast", help="simulated clock, as fast as possible")] = False,
        force: Annotated[bool, typer.Option("--force", help="replace --out if it exists")] = False,
    ) -> None:
        """Record a rig to a session file without a protocol."""
        from daq.rig import RigError, parse_rig_spec

        if duration is not None and duration <= 0:
            raise fail("--duration must be positive")
        try:
            parsed = parse_rig_spec(rig)
        except RigError as exc:
            raise fail(f"rig: {exc}") from None
        if fast and not parsed.simulated:
            raise fail("--fast needs a simulated rig (sim or sim:SEED)")
        if fast and duration is None:
            raise fail("--fast needs --duration (a simulated clock never reaches a Ctrl-C)")
        check_new_file(out, "--out", force=force)
        _record(rig, out, duration, fast)


def _record(spec: str, out: Path, duration: float | None, fast: bool) -> None:
    import datetime
    import platform

    from daq.cli.wiring import make_rig
    from daq.clock import Clock, SimulatedClock, SystemClock
    from daq.rig import RigError
    from daq.session import SessionWriteError, SessionWriter
    from daq.stream import Event, Health
    from daq.transports import TransportError

    clock: Clock = SimulatedClock() if fast else SystemClock()
    try:
        rig, world = make_rig(spec, clock)
    except (RigError, TransportError, OSError, ValueError, KeyError) as exc:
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
        if world is not None:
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
        raise fail(f"recording stopped: {exc}", code=1) from None
    finally:
        signal.signal(signal.SIGINT, previous)
        rig.close()
    typer.echo(f"recorded {(clock.now_ns() - start) / 1e9:.1f} s to {out}")
