"""`analyze export-bids`: session files as a Motion-BIDS dataset, checked by the official
validator when it is installed."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Annotated

import typer

from daq.cli_errors import fail, os_error_text


def _target(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise fail(f"--out: {out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise fail(f"--out: {out} is not empty; give a new folder, or --force to replace "
                       "an earlier export")
        if not (out / "dataset_description.json").exists():
            raise fail(f"--out: {out} is not a BIDS dataset; --force replaces only an earlier "
                       "export")


def run_export(paths: list[Path], out: Path, authors: list[str], institution: str | None,
               address: str | None, department: str | None, pseudonymize: bool,
               license_id: str, validate: bool, force: bool) -> None:
    """The body of ``analyze export-bids``."""
    from analysis.bids import validate as bv
    from analysis.bids.export import Institution, export_dataset
    from analysis.bids.layout import BidsError
    from analysis.cli.session import warn

    _target(out, force)
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        result = export_dataset(paths, tmp, authors=authors, license_id=license_id,
                                institution=Institution(institution, address, department),
                                pseudonymize=pseudonymize)
        if pseudonymize:  # the key that undoes the pseudonyms never goes into the dataset
            key = out.with_name(out.name + "-pseudonym-key.tsv")
            key.write_text("subject_id\tparticipant_id\n" + "".join(
                f"{s}\tsub-{lab}\n" for s, lab in result.subjects.items()), encoding="utf-8")
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BidsError as exc:
        raise fail(str(exc)) from None
    except OSError as exc:
        raise fail(f"cannot write the BIDS dataset to {out}: {os_error_text(exc)}; nothing "
                   "was written", code=1) from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    typer.echo(f"BIDS dataset: {out} ({len(result.subjects)} subject(s), {result.sessions} "
               f"session(s), {result.motion_bytes / 1e6:.0f} MB of motion data)")
    for w in result.warnings:
        warn(w)
    if pseudonymize:
        typer.echo(f"pseudonym key (keep it apart from the dataset): {key}")
    if not validate:
        return
    try:
        v = bv.validate(out)
    except bv.ValidatorMissingError as exc:
        typer.echo(f"not validated: {exc}", err=True)
        return
    typer.echo(f"bids-validator (schema {v.version}): {len(v.errors)} error(s), "
               f"{len(v.warnings)} warning(s)")
    for issue in v.errors:
        typer.echo(f"  error: {v.describe(issue)}")
    if v.errors:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    """Add this module's command to ``app``."""

    @app.command("export-bids")
    def export_bids_cmd(
        paths: Annotated[list[Path], typer.Argument(help="Session files (.mcap).")],
        out: Annotated[Path, typer.Option("--out", help="New folder for the BIDS dataset.")],
        author: Annotated[list[str] | None, typer.Option(
            "--author", help="An author of the dataset; repeat for each.")] = None,
        institution: Annotated[str | None, typer.Option(
            "--institution", help="Institution in charge of the rig.")] = None,
        address: Annotated[str | None, typer.Option(
            "--institution-address", help="Its address.")] = None,
        department: Annotated[str | None, typer.Option(
            "--department", help="Its department.")] = None,
        pseudonymize: Annotated[bool, typer.Option(
            "--pseudonymize", help="Subjects as sub-01, sub-02, ... (in the order of their "
            "ids); the key is written beside the dataset, not in it.")] = False,
        license_id: Annotated[str, typer.Option(
            "--license", help="The dataset's licence.")] = "CC0",
        validate: Annotated[bool, typer.Option(
            "--validate/--no-validate", help="Run the official BIDS validator on the export.")
        ] = True,
        force: Annotated[bool, typer.Option("--force", help="Replace an earlier export.")] = False,
    ) -> None:
        """Export sessions as a Motion-BIDS dataset (one tracking system per sensor, trials as
        events); participants.tsv holds pseudonymous ids and the optional subject facts only."""
        run_export(paths, out, author or [], institution, address, department, pseudonymize,
                   license_id, validate, force)
