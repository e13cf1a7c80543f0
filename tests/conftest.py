"""Shared test configuration."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--rig", default="sim",
                     help="the rig the hardware suite (tests/hardware, -m hardware) runs on: a "
                          "rig TOML file, or sim (the default: the simulated rig)")
