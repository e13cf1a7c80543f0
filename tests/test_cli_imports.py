"""Commands answer at once: starting ``daq`` or ``analyze`` loads the standard library and typer,
not the data libraries (each costs a second or more of start-up on a busy 2-core machine).

Each check runs in a fresh interpreter (``sys.modules`` of this test process is full of them).
An import-linter contract cannot express "not at module level" (it sees the imports inside
functions too), so these tests are the guard.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("numpy", "scipy", "pandas", "rerun", "matplotlib", "mcap", "pyarrow", "zstandard")

_PROBE = """
import json, sys
{body}
heavy = {heavy!r}
print(json.dumps({{"heavy": sorted(m for m in heavy if m in sys.modules),
                  "modules": sorted(m for m in sys.modules if m.split(".")[0] in
                                    ("daq", "analysis", "protocols"))}}), file=sys.stderr)
"""


def _loaded(body: str) -> dict[str, list[str]]:
    code = _PROBE.format(body=body, heavy=HEAVY)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    out: dict[str, list[str]] = json.loads(res.stderr.strip().splitlines()[-1])
    return out


def test_importing_both_clis_loads_no_data_library() -> None:
    assert _loaded("import daq.cli, analysis.cli")["heavy"] == []


@pytest.mark.parametrize(
    ("module", "argv"),
    [
        ("daq.cli", ["daq", "--help"]),
        ("daq.cli", ["daq", "info", "--help"]),
        ("daq.cli", ["daq", "run", "--help"]),
        ("daq.cli", ["daq", "decode", "--help"]),
        ("analysis.cli", ["analyze", "--help"]),
        ("analysis.cli", ["analyze", "session", "--help"]),
        ("analysis.cli", ["analyze", "model", "fit", "--help"]),
    ],
)
def test_help_of_a_command_loads_no_data_library(module: str, argv: list[str]) -> None:
    body = (f"import sys\nsys.argv = {argv!r}\nfrom {module} import main\n"
            "try:\n    main()\nexcept SystemExit:\n    pass")
    assert _loaded(body)["heavy"] == []


def test_analyze_reaches_the_error_path_without_the_daq_commands() -> None:
    modules = _loaded("import analysis.cli")["modules"]
    assert "daq.cli_errors" in modules
    assert not [m for m in modules if m == "daq.cli" or m.startswith("daq.cli.")]


def _decode(*args: str) -> list[str]:
    """The data libraries a real ``daq decode`` of a one-frame capture loads."""
    body = ("import sys, tempfile, os\n"
            "d = tempfile.mkdtemp()\n"
            "p = os.path.join(d, 'c.wit')\n"
            "open(p, 'wb').write(bytes((0x55, 0x51, 0, 8, 0, 0, 0, 0, 0, 0, 0xAE)))\n"
            f"sys.argv = ['daq', 'decode', p, *{list(args)!r}]\n"
            "sys.argv = [a.replace('DIR', d) for a in sys.argv]\n"
            "from daq.cli import main\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n")
    return _loaded(body)["heavy"]


def test_a_command_that_needs_a_library_still_loads_it() -> None:
    """The lazy imports are real: ``daq decode --stats`` of a file still decodes it."""
    assert "numpy" in _decode("--stats")


def test_decode_to_parquet_does_not_load_pandas() -> None:
    """The frame table goes from numpy to Arrow to Parquet without pandas (``pa.array`` of
    a numpy array would import it: 0.4 s of every ``daq decode --out``)."""
    heavy = _decode("--out", "DIR/t.parquet")
    assert "pyarrow" in heavy
    assert "pandas" not in heavy
