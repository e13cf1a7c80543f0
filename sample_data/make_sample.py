"""Regenerate sample_data/demo_nominal_200hz.mcap: the nominal simulated subject through
protocols/demo.toml with ``daq run --fast``, sensors at 200 Hz (the WitMotion documented
maximum output rate) instead of 1.6 kHz so that the file stays small.

Run from the repository root: ``.venv/bin/python sample_data/make_sample.py``.
"""

from __future__ import annotations

import sys

from daq.cli import app

OUT = "sample_data/demo_nominal_200hz.mcap"

if __name__ == "__main__":
    sys.exit(app(["run", "demo", "--rig", "sim", "--subject", "NOMINAL", "--rate", "200",
                  "--fast", "--yes", "--operator", "simulation", "--out", OUT],
                 standalone_mode=False))
