from daq.cli import app

app()
