"""The official BIDS validator on an exported dataset.

The current official validator is the schema-based one (3.x, Deno), published by the BIDS
maintainers on PyPI as ``bids-validator-deno`` (a Deno binary inside the wheel: no Node, runs
offline). The npm ``bids-validator`` package is the retired legacy validator (1.15, 2024),
which reads the first row of a headerless ``motion.tsv`` as column names.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

PROGRAM = "bids-validator-deno"


class ValidatorMissingError(Exception):
    """The validator is not installed."""


@dataclass
class Validation:
    """The validator's verdict: its issues by severity."""

    errors: list[dict[str, Any]] = field(default_factory=list)
    warnings: list[dict[str, Any]] = field(default_factory=list)
    version: str = ""

    @staticmethod
    def describe(issue: dict[str, Any]) -> str:
        """One line per issue: its code, where, and the validator's words."""
        where = issue.get("location") or ""
        msg = (issue.get("issueMessage") or "").strip().splitlines()
        return f"{issue.get('code')} {where}{': ' + msg[0] if msg else ''}"


def program() -> str:
    """The validator's path: beside this Python first (a venv), then on PATH."""
    here = Path(sys.executable).with_name(PROGRAM)
    found = str(here) if here.exists() else shutil.which(PROGRAM)
    if not found:
        raise ValidatorMissingError(f"{PROGRAM} is not installed (pip install 'wbv-lab[dev]' or "
                               f"pip install {PROGRAM})")
    return found


def validate(root: Path, *, cache_dir: Path | None = None, timeout_s: float = 300) -> Validation:
    """Run the validator on ``root`` (the first 1000 rows of each TSV, its default)."""
    env = dict(os.environ)
    if cache_dir is not None:
        env["DENO_DIR"] = str(cache_dir)  # Deno's own cache, out of the home folder
    proc = subprocess.run([program(), str(root), "--format", "json"], capture_output=True,
                          text=True, timeout=timeout_s, env=env, check=False)
    try:
        report = json.loads(proc.stdout)
    except ValueError:
        raise RuntimeError(f"{PROGRAM} gave no report (exit {proc.returncode}): "
                           f"{(proc.stderr or proc.stdout).strip()[-500:]}") from None
    issues = report.get("issues", {}).get("issues", [])
    return Validation([i for i in issues if i.get("severity") == "error"],
                      [i for i in issues if i.get("severity") == "warning"],
                      str(report.get("summary", {}).get("schemaVersion", "")))
