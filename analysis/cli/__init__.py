"""The ``analyze`` command: session analysis, cohort statistics and the biodynamic model.

A composition root: thin commands that parse arguments, call one library function and print.
``analyze SESSION.mcap`` is the default action; ``analyze group`` and ``analyze model`` are
sub-commands.
"""

from __future__ import annotations

import typer

from analysis.cli import model, session

app = typer.Typer(
    name="analyze",
    help="Analyse session files, cohorts of sessions, and the 4-DOF human-chair model.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)

for _module in (model, session):
    _module.register(app)
