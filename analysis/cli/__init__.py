"""The ``analyze`` command: session analysis, cohort statistics and the biodynamic model.

A composition root: thin commands that parse arguments, call one library function and print.
``analyze SESSION.mcap`` is the default action; ``analyze group`` and ``analyze model`` are
sub-commands.
"""

from __future__ import annotations

import sys

import typer

from analysis.cli import bids, cohort, model, session
from daq import cli_errors

app = typer.Typer(
    name="analyze",
    help="Analyse session files, cohorts of sessions, and the 4-DOF human-chair model.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    rich_markup_mode=None,  # plain help: rich's help formatter alone costs more than typer
)

for _module in (model, session, cohort, bids):
    _module.register(app)


#: Sub-command names; any other first argument is taken as a session file.
_COMMANDS = {"model", "group", "session", "demo", "export-bids", "--help", "-h"}


def main() -> None:
    """Entry point: ``analyze SESSION.mcap`` means ``analyze session SESSION.mcap``."""
    argv = sys.argv[1:]
    if argv and argv[0] not in _COMMANDS and not argv[0].startswith("-"):
        argv = ["session", *argv]
    cli_errors.main(app, args=argv, prog_name="analyze")
