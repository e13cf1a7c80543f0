"""Regenerate sample_data/demo_nominal_200hz.mcap: the nominal simulated subject through
protocols/demo.toml with ``daq run --fast``, sensors at 200 Hz (the WitMotion documented
maximum output rate) instead of 1.6 kHz so that the file stays small.

Run from the repository root: ``.venv/bin/python sample_data/make_sample.py``.
"""

from __future__ import annotations

import functools
import sys

import daq.cli.wiring as wiring
from daq.cli import app

RATE_HZ = 200.0
OUT = "sample_data/demo_nominal_200hz.mcap"

if __name__ == "__main__":
    # The only change from a plain `daq run`: the simulated sensors' rate.
    wiring.make_rig = functools.partial(wiring.make_rig, rate_hz=RATE_HZ)  # type: ignore[assignment]
    sys.exit(app(["run", "demo", "--rig", "sim", "--subject", "NOMINAL", "--fast", "--yes",
                  "--out", OUT], standalone_mode=False))
