"""The one error path of every command (``daq`` and ``analyze``), and their outputs; both CLIs
import it without loading each other's commands (standard library and typer only).

- Bad input: one line ``error: ...`` on stderr, no traceback, exit code 2 (:func:`fail`).
- A command that ran but could not finish (a full disk, a file it cannot write): one line,
  exit code 1, through :func:`main` whatever raised it; typer's usage errors one line too.
- Outputs are written under a temporary name beside the target and moved into place only
  when complete (:func:`staged_dir`, :func:`staged_file`): a failure leaves the previous
  output, or nothing, never half of one. Session files being recorded are the exception:
  they are written in place, crash-safe (docs/session-format.md, "Crash safety").
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path

import typer


def fail(message: str, code: int = 2) -> typer.Exit:
    """Print ``error: message`` on stderr and return the ``typer.Exit`` to raise.

    Usage: ``raise fail("--rate: must be positive")``. Code 2 means bad input; commands use 1
    for "ran, but found a problem" (a sensor that failed its probe, an aborted run).
    """
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


def os_error_text(exc: OSError, doing: str = "") -> str:
    """An OSError in the operator's words: "disk full while writing X", "cannot read X: ..."."""
    name = exc.filename if exc.filename is not None else ""
    what = f"{doing} {name}".strip() if doing else str(name)
    if exc.errno == errno.ENOSPC:
        return f"disk full{' while writing ' + str(name) if name else ''}"
    reason = exc.strerror or str(exc)
    return f"{what}: {reason}" if what else reason


def main(app: typer.Typer, args: list[str] | None = None, prog_name: str | None = None) -> None:
    """Run ``app`` so that nothing a command raises reaches the user as a traceback.

    A usage error (a missing argument, a value of the wrong type) is one line, exit 2, as
    every bad input; an OSError that escapes a command (a full disk, a file it cannot write)
    one line, exit 1; a bug one line, exit 1.
    """
    try:
        code = app(args=args, prog_name=prog_name, standalone_mode=False)
    except (typer.Abort, KeyboardInterrupt):
        typer.echo("error: interrupted", err=True)
        sys.exit(130)
    except typer.TyperException as exc:  # typer's usage errors
        message = exc.format_message()
        # a usage error's context (its command's path) is on a class typer does not export
        ctx = getattr(exc, "ctx", None)
        hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        if message.strip():  # empty: the help was shown (a command given no arguments)
            typer.echo(f"error: {' '.join(message.split())}{hint}", err=True)
        sys.exit(exc.exit_code)
    except OSError as exc:
        typer.echo(f"error: {os_error_text(exc)}", err=True)
        sys.exit(1)
    except Exception as exc:
        typer.echo(f"error: unexpected {type(exc).__name__}: {exc} (a bug: please report it "
                   "with the command line)", err=True)
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)


def _creatable(path: Path, option: str) -> None:
    """The nearest existing folder above ``path`` must be a writable folder."""
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise fail(f"{option}: cannot create {path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK):
        raise fail(f"{option}: cannot create {path}: {parent} is not writable")


def check_new_file(path: Path, option: str, *, force: bool) -> None:
    """Refuse to write over an existing file (``--force`` allows it), into a folder, or where
    no file can be created."""
    if path.is_dir():
        raise fail(f"{option}: {path} is a folder, not a file")
    if path.exists() and not force:
        raise fail(f"{option}: {path} exists; choose another file, or give --force to "
                   "replace it")
    _creatable(path, option)


def check_out_dir(path: Path, option: str = "--out") -> None:
    """An output folder: it may exist (files in it are replaced), but not as a file."""
    if path.exists() and not path.is_dir():
        raise fail(f"{option}: {path} exists and is not a folder")
    _creatable(path, option)


def _partial(target: Path) -> Path:
    return target.with_name(f".{target.name}.partial-{os.getpid()}")


@contextlib.contextmanager
def staged_dir(target: Path) -> Iterator[Path]:
    """A temporary folder beside ``target``; on success its files are moved into ``target``
    (replacing files of the same name), on failure it is removed.

    The caller writes every output into the yielded folder. Moving a file within one file
    system needs no space, so a full disk stops the command before anything is moved.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _partial(target)
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
        target.mkdir(exist_ok=True)
        for src in sorted(tmp.rglob("*"), key=lambda p: len(p.parts)):
            dst = target / src.relative_to(tmp)
            if src.is_dir():
                dst.mkdir(exist_ok=True)
            else:
                os.replace(src, dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def staged_file(target: Path) -> Iterator[Path]:
    """A temporary file name beside ``target``, moved onto ``target`` when the block ends
    without an error (removed otherwise)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _partial(target)
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def relocate(path: Path, staging: Path, target: Path) -> Path:
    """Where ``path``, written under ``staging``, is once moved into ``target``."""
    try:
        return target / Path(path).relative_to(staging)
    except ValueError:
        return Path(path)
