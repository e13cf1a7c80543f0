"""Signal functions without I/O, used on-line (the runner, the live dashboard) and after the
fact (the analysis): the bottom of the house, importing nothing of ours."""
