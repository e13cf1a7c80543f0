"""`python -m daq`."""

from daq.cli import app

app()
