"""The ``daq`` command: acquisition, recording and protocol runs.

This package is a composition root: its modules alone may wire ``daq``, ``protocols`` and
``analysis`` together. Each module registers its commands on the one typer app.
"""

from __future__ import annotations

import typer

from daq import cli_errors
from daq.cli import check, decode, devices, live, run, session, simdevice

app = typer.Typer(
    name="daq",
    help="Acquire, record and replay WT9011G4K sensor data; run experiment protocols.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    rich_markup_mode=None,  # plain help: rich's help formatter alone costs more than typer
)

for _module in (devices, simdevice, decode, session, run, check, live):
    _module.register(app)


def main() -> None:
    """The ``daq`` command (console script): the app behind the one error path."""
    cli_errors.main(app, prog_name="daq")
