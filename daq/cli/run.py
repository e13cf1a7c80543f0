"""`daq run`: a protocol on a rig, recorded to one session file.

Composition only: load the protocol, open the rig and the session file, wire the simulated
subject's posture to the prompts, hand everything to ``protocols.runner.Runner``.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import re
import uuid
from dataclasses import dataclass, field
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from daq.cli.live import (
    LiveConnect,
    LiveFlag,
    LiveMemory,
    LiveOptions,
    LiveSave,
    LiveWeb,
    open_dashboard,
    planned_trials,
)
from daq.cli.stop_signals import StopSignals
from daq.cli_errors import check_new_file, fail
from daq.clock import Clock, SimulatedClock, SystemClock
from daq.events import Event

if TYPE_CHECKING:  # numpy-backed: loaded when a run starts, not by --help
    from daq.stream import StreamItem

_SUBJECT = re.compile(r"[A-Za-z0-9_-]{1,32}")


def _software_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("wbv-lab")
    except PackageNotFoundError:
        return "unknown"


def _progress(item: StreamItem, t0_ns: int = 0) -> None:
    """One line per finished trial, flushed: scripts (and the kill -9 test) follow it.

    Times are seconds since ``t0_ns``, the clock time at the start of this run.
    """
    if isinstance(item, Event) and item.kind == "trial_end":
        reason = f" ({item.message})" if item.message else ""
        typer.echo(f"[{(item.t_ns - t0_ns) / 1e9:9.1f} s] {item.trial_id} {item.outcome}"
                   f"{reason}")


def _check_rig_spec(spec: str, proto: Any) -> None:
    """Check the rig file (or sim spec) as ``load_rig`` does, without opening any sensor, and
    that a simulated subject can take every posture of the protocol."""
    from daq.rig import RigError, parse_rig_spec

    try:
        parsed = parse_rig_spec(spec)
    except RigError as exc:
        raise fail(f"--rig: {exc}") from None
    if parsed.simulated:
        from analysis.model import POSTURES

        unknown = [p.name for p in proto.postures if p.name not in POSTURES]
        if unknown:
            raise fail(f"protocol {proto.name}: the simulated subject knows the postures "
                       f"{', '.join(POSTURES)}, not {unknown[0]!r}")


def _dry_run(plan: Any, fmt: str) -> None:
    if fmt == "json":
        typer.echo(plan.to_json())
        return
    for i, t in enumerate(plan.trials, 1):
        extra = f"  {t.status}: {t.reason}" if t.status != "planned" else (
            "  (asks for confirmation)" if t.confirm else "")
        typer.echo(f"{i:4d}  {t.trial_id:16s} {t.posture:4s} {t.frequency_hz:5.2f} Hz  "
                   f"repeat {t.repeat}  hold {t.hold_s:g} s  rest {t.rest_s:g} s{extra}")
    typer.echo(f"{len(plan.trials)} trials, {plan.total_s / 3600:.2f} h")


def register(app: typer.Typer) -> None:
    """Add ``daq run`` to ``app``."""

    @app.command("run")
    def run(
        protocol: Annotated[str, typer.Argument(
            help="Protocol TOML file, or a shipped protocol: paper, demo.")],
        rig: Annotated[str, typer.Option(
            "--rig", help="Rig TOML file, or sim / sim:SEED for the simulated rig.")],
        subject: Annotated[str, typer.Option(
            "--subject", help="Pseudonymous subject id (letters, digits, _ -), e.g. S03.")],
        out: Annotated[Path | None, typer.Option(
            "--out", help="Session file to write (default out/SUBJECT-PROTOCOL-TIME.mcap).")
        ] = None,
        resume: Annotated[Path | None, typer.Option(
            "--resume", help="Continue this interrupted session: completed trials are kept.")
        ] = None,
        fast: Annotated[bool, typer.Option(
            "--fast", help="Simulated rig on a simulated clock, as fast as possible "
            "(implies --yes).")] = False,
        yes: Annotated[bool, typer.Option("--yes", help="Answer every prompt.")] = False,
        rate: Annotated[float | None, typer.Option(
            "--rate", help="Sampling rate of the simulated rig, Hz (default 1600).")] = None,
        dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the plan.")] = False,
        fmt: Annotated[str, typer.Option("--format", help="Dry run: text or json.")] = "text",
        operator: Annotated[str, typer.Option("--operator", help="Operator's name.")] = "",
        notes: Annotated[str, typer.Option("--notes", help="Free notes for the session.")] = "",
        age: Annotated[int | None, typer.Option(
            "--age", help="Subject's age, years (optional).")] = None,
        mass: Annotated[float | None, typer.Option(
            "--mass", help="Subject's body mass, kg (optional).")] = None,
        height: Annotated[float | None, typer.Option(
            "--height", help="Subject's height, m (optional).")] = None,
        live: LiveFlag = False,
        live_connect: LiveConnect = None,
        live_web: LiveWeb = False,
        live_save: LiveSave = None,
        live_memory: LiveMemory = "2GiB",
        force: Annotated[bool, typer.Option(
            "--force", help="Replace --out if it is an existing file.")] = False,
        rig_check: Annotated[Path | None, typer.Option(
            "--rig-check", help="The rig certificate of `daq check` (JSON), stored in the "
            "session; warns when missing, failed, old, or made with other sensors.")] = None,
    ) -> None:
        """Run a protocol with a subject and record the session."""
        from protocols.definition import ProtocolError, expand_plan, load_protocol, remaining

        if fmt not in ("text", "json"):
            raise fail(f"--format: must be text or json, got {fmt!r}")
        try:
            proto = load_protocol(protocol)
        except ProtocolError as exc:
            raise fail(str(exc)) from None
        if not _SUBJECT.fullmatch(subject):
            raise fail(f"--subject: {subject!r} is not a pseudonymous id "
                        "(1-32 letters, digits, _ or -; no names)")
        subject_info = _subject_info(age, mass, height)
        try:
            plan = expand_plan(proto, subject)
        except ValueError as exc:
            raise fail(f"--subject: {exc}") from None

        whole_plan = plan  # before --resume takes the kept trials out: "trial N of M"
        session = None
        done: set[str] = set()
        if resume is not None:
            from daq.cli.session import loss_lines, open_or_fail

            session = open_or_fail(resume, "--resume")
            records = session.trials()
            was = session.metadata.get("subject", {}).get("id")
            if was is not None and was != subject:
                raise fail(f"--resume: {resume} is a session of subject {was}, not {subject}")
            if session.damaged:
                touched = [r.trial_id for r in records if "damaged part" in r.reason]
                typer.echo(f"warning: --resume: {resume} is damaged; its readable parts are "
                           "kept" + (f", {len(touched)} trials that lost data in the damaged "
                                     "parts are run again" if touched else ""), err=True)
                for line in loss_lines(session):
                    typer.echo(f"  {line}", err=True)
            # what the first run recorded of the subject, unless given again
            subject_info = {**{k: v for k, v in session.metadata.get("subject", {}).items()
                               if k != "id"}, **subject_info}
            ids = {t.trial_id for t in plan.trials}
            done = {r.trial_id for r in records if r.status == "completed" and r.trial_id in ids}
            plan = remaining(plan, done)

        _check_rig_spec(rig, proto)  # a rehearsal catches a bad rig file too
        certificate = _load_rig_check(rig_check)
        if dry_run:
            _dry_run(plan, fmt)
            return

        from daq.rig import parse_rig_spec

        simulated = parse_rig_spec(rig).simulated
        if fast and not simulated:
            raise fail(f"--fast needs the simulated rig (--rig sim or sim:SEED), not {rig!r}")
        if rate is not None:
            if not simulated:
                raise fail(f"--rate sets the simulated rig's rate (--rig sim or sim:SEED); "
                            f"{rig!r} takes its rates from the rig file")
            if not 0 < rate <= 10_000:
                raise fail(f"--rate: must be a rate in Hz between 0 and 10000, not {rate:g}")
        live_opts = LiveOptions(live, live_connect, live_web, live_save, live_memory)
        live_opts.check()

        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
        target = out or (resume if resume is not None
                         else Path("out") / f"{subject}-{proto.name}-{stamp}.mcap")
        if resume is None or target.resolve() != resume.resolve():
            check_new_file(target, "--out", force=force)
        # A resumed session is written beside the interrupted file, checked, and only then
        # takes its name; the interrupted file is kept beside it, renamed.
        in_place = resume is not None and target.resolve() == resume.resolve()
        path = _free_name(target.with_name(f"{target.stem}.resumed.mcap")) if in_place \
            else target
        path.parent.mkdir(parents=True, exist_ok=True)
        end = _record(
            proto, plan, session, done, rig, path, fast=fast, yes=yes or fast,
            operator=operator, notes=notes, live_opts=live_opts, rate_hz=rate,
            final_path=target, subject_info=subject_info, whole_plan=whole_plan,
            rig_check=(certificate, rig_check))
        code, complete, outcomes, copied = end.code, end.complete, end.outcomes, end.copied
        resume_hint = (f"daq run {protocol} --rig {rig} --subject {subject} --resume {path}"
                       f"{' --fast' if fast else ''}")
        if session is not None and resume is not None:
            from daq.session.recover import verify_copy

            if not complete:
                if path.exists():
                    typer.echo(f"{resume} is unchanged; the partial result is in {path}",
                               err=True)
                raise typer.Exit(code or 1)
            problems = verify_copy(path, session, copied) if copied is not None else []
            if problems:
                raise fail(f"the resumed file {path} does not hold every trial it copied from "
                           f"{resume} ({'; '.join(problems[:4])}); {resume} is unchanged",
                           code=1)
            if in_place:
                kept = _free_name(resume.with_name(f"{resume.stem}.before-resume.mcap"))
                os.rename(resume, kept)
                os.rename(path, target)
                typer.echo(f"{target}: the resumed session (checked: every kept trial is in "
                           f"it); the interrupted file is kept as {kept}")
        elif not complete and path.exists():
            typer.echo(f"to go on from what was recorded: {resume_hint}", err=True)
        if complete:
            _next_steps(target, protocol, rig, subject, len(plan.trials) + len(done), done,
                        outcomes, fast)
        if code:
            raise typer.Exit(code)


def _load_rig_check(path: Path | None) -> Any:
    """The certificate of ``--rig-check``, or None; a file that is no certificate is an
    error before anything is opened."""
    if path is None:
        return None
    from protocols.check.certificate import CertificateError, load

    try:
        return load(path)
    except CertificateError as exc:
        raise fail(f"--rig-check: {exc}") from None


def _device_ids(rig: Any, rig_md: dict[str, str], cert: Any) -> dict[str, str]:
    """The rig's device ids as its metadata names them; with a certificate to compare, the
    ids the rig file does not name are read from the sensors (a few register reads)."""
    from daq.transports import TransportError

    ids = {k: v for k, v in rig_md.items() if k.endswith(".device_id")}
    if cert is None:
        return ids
    for p, sensor in rig.sensors.items():
        if f"{p}.device_id" not in ids:
            with contextlib.suppress(TransportError):
                ids[f"{p}.device_id"] = sensor.device.read_device_id()
    return ids


def rig_check_record(cert: Any, path: Path | None, rig_md: dict[str, str], *,
                     simulated: bool) -> dict[str, str]:
    """The session's ``rig_check`` metadata, after warning on stderr about what is wrong with
    the certificate (failed, old, other sensors; missing, on a real rig: a simulated rig has
    no sensors to check, and its sessions record the missing certificate all the same)."""
    from protocols.check.certificate import assess, metadata

    devices = {k.removesuffix(".device_id"): v for k, v in rig_md.items()
               if k.endswith(".device_id")}
    warnings = assess(cert, devices)
    for w in warnings if cert is not None or not simulated else []:
        typer.echo(f"warning: rig check: {w}", err=True)
    return metadata(cert, path, warnings)


def _free_name(path: Path) -> Path:
    """``path``, or ``stem-2.mcap``, ``stem-3.mcap``, ... if it exists: nothing is replaced."""
    candidate, n = path, 1
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
    return candidate


def _subject_info(age: int | None, mass: float | None, height: float | None) -> dict[str, str]:
    """The optional subject facts, checked for plausible adult values (units say the rest)."""
    info: dict[str, str] = {}
    for name, key, value, lo, hi, unit in (
            ("--age", "age_years", age, 16, 100, "years"),
            ("--mass", "mass_kg", mass, 30, 250, "kg"),
            ("--height", "height_m", height, 1.0, 2.5, "m")):
        if value is None:
            continue
        if not lo <= value <= hi:
            raise fail(f"{name}: {value:g} {unit} is outside {lo:g}-{hi:g} {unit}"
                       + (" (give metres, e.g. 1.78)" if key == "height_m" and value > 3 else ""))
        info[key] = f"{value:g}"
    return info


def _next_steps(path: Path, protocol: str, rig: str, subject: str, planned: int,
                kept: set[str], outcomes: list[Any], fast: bool) -> None:
    """What the session file holds (``kept`` trials of a resumed file, and this run's
    ``outcomes``), and the commands that come next. Reopening the file instead would cost
    seconds on a 3-hour session."""
    from collections import Counter

    counts = Counter(o.outcome for o in outcomes)
    counts["completed"] += len(kept)
    done = kept | {o.trial_id for o in outcomes if o.outcome == "completed"}
    order = ["completed", *sorted(set(counts) - {"completed"})]
    words = ", ".join(f"{counts[s]} {s}" for s in order if counts[s])
    left = planned - len(done)
    typer.echo(f"trials: {words or 'none'}; "
               + (f"{left} of {planned} planned still to run" if left > 0
                  else "every planned trial is done"))
    if left > 0:
        typer.echo(f"to run the rest: daq run {protocol} --rig {rig} --subject {subject} "
                   f"--resume {path}{' --fast' if fast else ''}")
    if done:
        typer.echo(f"to analyse it:   analyze {path} --out out/{path.stem}")


class ExitReason(StrEnum):
    """Why a recording ended; ``code`` is the exit status the command gives for it."""

    DONE = "done"
    ABORTED = "aborted"  #: by the operator, the exposure limit or a lost sensor
    INTERRUPTED = "interrupted"  #: by a stop signal: Ctrl-C, SIGTERM, SIGHUP
    WRITE_ERROR = "write error"
    RIG_ERROR = "rig error"

    @property
    def code(self) -> int:
        """0 done, 1 aborted or write error, 2 a rig that cannot be opened, 130 interrupted."""
        return {"done": 0, "interrupted": 130, "rig error": 2}.get(self.value, 1)


@dataclass
class RecordingEnd:
    """How ``_record`` ended: why, whether the file was closed complete, the run's trial
    outcomes, and what a resume copied."""

    reason: ExitReason
    complete: bool = False
    outcomes: list[Any] = field(default_factory=list)
    copied: Any = None

    @property
    def code(self) -> int:
        """The command's exit status."""
        return self.reason.code


def _record(proto: Any, plan: Any, session: Any, done: set[str], rig_spec: str, path: Path, *,
            fast: bool, yes: bool, operator: str, notes: str,
            live_opts: LiveOptions, rate_hz: float | None = None,
            final_path: Path | None = None,
            subject_info: dict[str, str] | None = None,
            whole_plan: Any = None,
            rig_check: tuple[Any, Path | None] = (None, None)) -> RecordingEnd:
    """Run and record (``rate_hz``: the simulated rig's rate, Hz; ``whole_plan``: the plan
    before a resume took out its ``done`` trials, for the dashboard; ``rig_check``: the
    certificate of ``daq check`` and its file, or Nones); returns how it ended."""
    from daq.cli.wiring import make_rig
    from daq.rig import RigError
    from daq.session import SessionWriteError, SessionWriter
    from daq.stream import Bus
    from protocols.exciter import Exciter, ManualExciter, SimExciter
    from protocols.interfaces import Operator
    from protocols.operator import AutoOperator, TerminalOperator
    from protocols.runner import Runner, session_metadata

    start_ns = 0
    if session is not None:
        start_ns = max([e.t_ns for e in session.events] or [0]) + 1_000_000_000
    clock: Clock = SimulatedClock(start_ns) if fast else SystemClock()
    try:
        rig, world = (make_rig(rig_spec, clock) if rate_hz is None
                      else make_rig(rig_spec, clock, rate_hz=rate_hz))
    except (RigError, OSError, ValueError) as exc:
        typer.echo(f"error: --rig: {exc}", err=True)
        return RecordingEnd(ExitReason.RIG_ERROR)
    try:
        # fsync protects against power loss, which a simulated run does not meet; the page
        # cache survives a killed process, so --fast keeps its crash safety without it.
        writer = SessionWriter(path, fsync=not fast)
    except SessionWriteError as exc:
        rig.close()
        typer.echo(f"error: {exc}", err=True)
        return RecordingEnd(ExitReason.WRITE_ERROR)
    dash = None
    end = RecordingEnd(ExitReason.WRITE_ERROR)
    try:
        md = session_metadata(
            proto, plan, session_id=uuid.uuid4().hex[:12], operator=operator, notes=notes,
            rig=rig.metadata(), software=_software_version(),
            simulation=world.truth() if world is not None else None, subject=subject_info)
        md["rig_check"] = rig_check_record(*rig_check, _device_ids(rig, md["rig"], rig_check[0]),
                                           simulated=world is not None)
        carried = _kept_vdv(session)
        if session is not None:
            md["session"]["resumed_from"] = str(session.path)
            md["session"]["kept_trials"] = str(len(done))
            # the subject's dose before this run: the resumed file keeps it even if this run
            # stops before its guard's first reading
            md["session"]["exposure_carried_vdv_m_s175"] = f"{carried:.4f}"
        for name, rec in md.items():
            writer.add_metadata(name, rec)
        writer.add_attachment("protocol.toml", "application/toml", proto.text.encode())
        if session is not None and done:
            end.copied = writer.copy_trials_from(session, sorted(done))
        bus = Bus()
        bus.subscribe(writer, critical=True, name="session file")
        t0_ns = clock.now_ns()
        dash = open_dashboard(live_opts, recording_name=path.stem,
                              postures=[p.name for p in proto.postures], t0_ns=t0_ns,
                              plan=planned_trials(whole_plan or plan), done=done)
        if dash is not None:
            bus.subscribe(dash, name="live dashboard")
        exciter: Exciter = SimExciter(world.motor) if world is not None else ManualExciter()
        op: Operator
        if yes:
            bus.subscribe(functools.partial(_progress, t0_ns=t0_ns), name="progress")
            op = AutoOperator()
        else:
            op = TerminalOperator(live=dash.freshness if dash is not None else None)

        def on_prompt(trial: Any) -> None:
            if world is not None:
                world.set_posture(trial.posture)

        # Polling costs mostly per call, so a simulated run steps its clock up to 1 s of session
        # time per poll, never past a deadline of the runner (the sensors still cut 100 ms
        # batches); a real one polls every 50 ms, for commands to act at once.
        stop = StopSignals()
        runner = Runner(proto, plan, rig, bus, clock, exciter, op, on_prompt=on_prompt,
                        tick_s=0.1 if fast else 0.05, max_tick_s=4.0 if fast else None,
                        initial_vdv_m_s175=carried, stop_requested=stop.requested)
        try:
            with stop:
                result = runner.run()
        finally:
            op.close()
        writer.close()
        end.complete, end.outcomes = True, result.outcomes
        end.reason = (ExitReason.DONE if result.state.value == "done"
                      else ExitReason.ABORTED if result.interrupted_by is None
                      else ExitReason.INTERRUPTED)
        size_mb = path.stat().st_size / 1e6
        # a resumed session is written beside its input, which it replaces once complete
        typer.echo(f"{result.message}; session file {final_path or path} ({size_mb:.1f} MB)")
    except SessionWriteError as exc:
        typer.echo(f"error: recording stopped: {exc}", err=True)
        typer.echo(f"the file {path} is readable up to the last complete chunk", err=True)
        end.reason = ExitReason.WRITE_ERROR
    finally:
        with contextlib.suppress(SessionWriteError):
            writer.close()
        if dash is not None:
            dash.close()
        rig.close()
    return end


def _kept_vdv(session: Any) -> float:
    """The subject's cumulative VDV in the interrupted session (m/s^1.75): its guard's last
    reading (the guard counts every second of the seat, in trials or not, and reads every
    second), or what that session itself carried over if it stopped before a reading. What the
    subject received counts, whether the trial was kept or not."""
    if session is None:
        return 0.0
    from analysis.exposure import guard_readings

    guard, carried = guard_readings(session.events, session.metadata)
    return max(guard, carried) if math.isfinite(guard) else carried
