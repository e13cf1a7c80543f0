"""How every command reports bad input: one line on stderr, no traceback, exit code 2."""

from __future__ import annotations

import typer


def fail(message: str, code: int = 2) -> typer.Exit:
    """Print ``error: message`` on stderr and return the ``typer.Exit`` to raise.

    Usage: ``raise fail("--rate: must be positive")``. Code 2 means bad input; commands use 1
    for "ran, but found a problem" (a sensor that failed its probe, an aborted run).
    """
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)
