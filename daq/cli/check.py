"""`daq check RIG`: the guided rig check and its certificate (``protocols/check``,
``docs/rig-check.md``).

Composition only: open the rig (the simulated one gets a world without a subject, its faults
and a hand that taps), hand it to ``protocols.check.RigCheck``, write the certificate.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any

import typer

from daq.cli_errors import check_new_file, fail

FAULT_HELP = (
    "Simulated rig only: a fault to inject, PLACEMENT:KIND, PLACEMENT:KIND@AT_S or "
    "PLACEMENT:KIND@AT_S:KEY=VALUE,... (AT_S: seconds from the start), e.g. "
    "seat:wrong_baud, plate:silent, forehead:upside_down, backhead:drift:ms_per_min=3, "
    "seat:seat_decoupled, plate:noisy:factor=10, plate:loose. Repeatable.")
#: the host-side speed a ``wrong_baud`` fault opens the port at
WRONG_BAUD = 115200


class _Echo:
    """Prompts on the terminal: questions wait for y / n (``--yes`` answers y)."""

    def __init__(self, yes: bool) -> None:
        self.yes = yes

    def say(self, text: str) -> None:
        typer.echo(text)

    def ask(self, text: str) -> bool:
        if self.yes:
            typer.echo(f"{text} y (--yes)")
            return True
        while True:
            answer = str(typer.prompt(text, default="y", show_default=False)).strip().lower()
            if answer in ("y", "yes", "n", "no"):
                return answer.startswith("y")


def _parse_faults(texts: list[str]) -> list[tuple[str, str, dict[str, Any]]]:
    from daq.cli.simdevice import parse_fault
    from daq.sim.world import FAULT_KINDS
    from daq.stream import PLACEMENTS

    out: list[tuple[str, str, dict[str, Any]]] = []
    for text in texts:
        placement, _, rest = text.partition(":")
        if placement not in PLACEMENTS or not rest:
            raise fail(f"--fault {text!r}: expected PLACEMENT:KIND with a placement of "
                       f"{', '.join(PLACEMENTS)}")
        kind = rest.partition(":")[0].partition("@")[0]
        if kind == "wrong_baud":
            out.append((placement, kind, {}))
            continue
        if kind not in FAULT_KINDS:
            raise fail(f"--fault {text!r}: unknown fault {kind!r}; choose from wrong_baud, "
                       f"{', '.join(FAULT_KINDS)}")
        try:
            kind, kw = parse_fault(rest)
        except ValueError as exc:
            raise fail(f"--fault: {exc}") from None
        out.append((placement, kind, kw))
    return out


def register(app: typer.Typer) -> None:
    """Add ``daq check`` to ``app``."""

    @app.command("check")
    def check(
        rig: Annotated[str, typer.Argument(
            help="Rig TOML file, or sim / sim:SEED for the simulated rig (as daq run --rig).")],
        out: Annotated[Path | None, typer.Option(
            "--out", help="Certificate to write (JSON; the HTML page goes beside it). "
            "Default out/rig-check-TIME.json.")] = None,
        yes: Annotated[bool, typer.Option(
            "--yes", help="Answer every prompt; on the simulated rig the simulator taps and "
            "drives the plate.")] = False,
        frequency: Annotated[float, typer.Option(
            "--frequency", help="Drive step: the motor frequency, Hz.")] = 4.0,
        still: Annotated[float, typer.Option(
            "--still-s", help="Still step: seconds at rest (10-30).")] = 10.0,
        fault: Annotated[list[str] | None, typer.Option("--fault", help=FAULT_HELP)] = None,
        force: Annotated[bool, typer.Option(
            "--force", help="Replace --out if it exists.")] = False,
    ) -> None:
        """Check the rig before a session: identity, still, synchronisation, drive; write a
        certificate. Exit status 0 only when no step failed."""
        from daq.rig import RigError, parse_rig_spec

        try:
            spec = parse_rig_spec(rig)
        except RigError as exc:
            raise fail(f"RIG: {exc}") from None
        if not 0.5 <= frequency <= 20:
            raise fail(f"--frequency: {frequency:g} Hz is outside 0.5-20 Hz")
        if not 10 <= still <= 30:
            raise fail(f"--still-s: {still:g} s is outside 10-30 s")
        faults = _parse_faults(fault or [])
        if faults and not spec.simulated:
            raise fail("--fault: faults are injected into the simulated rig only (RIG sim)")
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
        target = out or Path("out") / f"rig-check-{stamp}.json"
        check_new_file(target, "--out", force=force)
        target.parent.mkdir(parents=True, exist_ok=True)
        code = _run(rig, spec, target, yes=yes, frequency=frequency, still_s=still,
                    faults=faults)
        raise typer.Exit(code)


def open_check(rig_text: str, spec: Any, clock: Any, options: Any,
               faults: list[tuple[str, str, dict[str, Any]]]) -> tuple[Any, Any, Any]:
    """The rig, the exciter and (simulated rig) the hand that taps, for a check of
    ``rig_text``; ``options`` gets the device ids and gravity axes to expect. Raises
    ``RigError``."""
    from daq.cli.wiring import make_rig
    from protocols.exciter import Exciter, ManualExciter, SimExciter

    rig, world = make_rig(rig_text, clock, subject=False)
    for p, s in rig.sensors.items():
        options.device_ids[p] = s.device_id or s.transport.device_id
    for s in spec.sensors:
        if s.gravity is not None:
            options.gravity[s.placement] = s.gravity
    exciter: Exciter = ManualExciter()
    tap = None
    if world is not None:
        # the patches as mounted, before any fault turns one over
        options.gravity = {p: world.rotation[p][2].copy() for p in rig.sensors}
        exciter = SimExciter(world.motor)

        def tap(at_s: float) -> None:
            world.inject("tap", "plate", at_s=at_s)

        for placement, kind, kw in faults:
            if kind == "wrong_baud":
                rig.sensors[placement].transport.set_baud(WRONG_BAUD)
            else:
                world.inject(kind, placement, **kw)
    return rig, exciter, tap


def _run(rig_text: str, spec: Any, target: Path, *, yes: bool, frequency: float,
         still_s: float, faults: list[tuple[str, str, dict[str, Any]]]) -> int:
    from daq.cli.run import _software_version
    from daq.clock import Clock, SimulatedClock, SystemClock
    from daq.rig import RigError
    from protocols.check import certificate
    from protocols.check.procedure import CheckOptions, RigCheck

    clock: Clock = SimulatedClock(0) if spec.simulated else SystemClock()
    opts = CheckOptions(frequency_hz=frequency, still_s=still_s, unattended=yes)
    try:
        rig, exciter, tap = open_check(rig_text, spec, clock, opts, faults)
    except (RigError, OSError, ValueError) as exc:
        typer.echo(f"error: RIG: {exc}", err=True)
        return 2
    with rig:
        procedure = RigCheck(rig, clock, exciter, _Echo(yes), opts, tap=tap,
                             tick_s=0.1 if spec.simulated else 0.02)
        try:
            steps = procedure.run()
        except KeyboardInterrupt:
            procedure.stopped = "interrupted (Ctrl-C)"
            steps = procedure.steps
            exciter.stop()
        cert = certificate.build([s.as_dict() for s in steps], procedure.verdict(),
                                 rig=rig_text, simulated=spec.simulated,
                                 devices=procedure.devices(), software=_software_version(),
                                 stopped=procedure.stopped,
                                 options={"frequency_hz": frequency, "still_s": still_s,
                                          "faults": [f"{p}:{k}" for p, k, _ in faults]})
    verdict = cert["verdict"]
    page = certificate.write(cert, target)
    typer.echo("")
    for st in steps:
        typer.echo(f"{st.title:24s} {st.verdict.upper():5s} {st.reason}")
    typer.echo(f"rig check: {verdict.upper()}; certificate {target}, page {page}")
    if spec.simulated:
        typer.echo("note: a simulated check shows that the check works, not that real sensors "
                   "do (see the certificate's note)")
    if verdict != "fail":
        typer.echo(f"to record with it: daq run PROTOCOL --rig {rig_text} --subject ID "
                   f"--rig-check {target}")
    return 1 if verdict == "fail" else 0
