"""The old layout and the new, and damage on a real demo session (36 trials), analysed.

``sample_data/demo_nominal_200hz.mcap`` is a format-2 file (the layout before issue 14). It is
copied message for message into a format-3 file (``daq recover`` does the copy: the same
run in the new layout), and both must analyse to the same numbers. The same copy, damaged
in each way of issue 14, must keep at least 35 of its 36 trials through ``daq info``,
``daq recover`` and ``analyze``, each kept trial with the numbers of the intact file.
These read a 14 MB file several times: slow tests (CI runs them).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from analysis.trials import SessionAnalysis, analyze_session
from daq.cli.session import summarise
from daq.session import open_session
from daq.session.recover import recover
from tests.daq.damage import DAMAGES

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "demo_nominal_200hz.mcap"
pytestmark = pytest.mark.slow


def _numbers_of(an: SessionAnalysis) -> dict[str, tuple[float, ...]]:
    """Per usable trial: its estimates and quality numbers, as analyze computes them."""
    return {r.trial_id: (r.f_plate_hz, r.f_seat_hz, r.seat_amp_m_s2, r.seat_vdv,
                         *(r.stht[k] for k in sorted(r.stht)))
            for r in an.usable()}


def _numbers(path: Path) -> dict[str, tuple[float, ...]]:
    return _numbers_of(analyze_session(str(path)))


@pytest.fixture(scope="module")
def analysed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SessionAnalysis]:
    """The sample copied into the new layout, and its analysis (made once for the module)."""
    new = tmp_path_factory.mktemp("demo") / "demo_v3.mcap"
    recover(SAMPLE, new)
    return new, analyze_session(str(new))


@pytest.fixture(scope="module")
def demo(analysed: tuple[Path, SessionAnalysis]) -> tuple[Path, dict[str, tuple[float, ...]]]:
    new, an = analysed
    return new, _numbers_of(an)


def test_old_and_new_layout_of_the_same_run_analyse_to_the_same_numbers(
        analysed: tuple[Path, SessionAnalysis]) -> None:
    new, b = analysed
    old_s, new_s = open_session(SAMPLE), open_session(new)
    assert old_s.library.endswith("/2")
    assert new_s.library.endswith("/3")
    assert new_s.indexed
    assert not old_s.damaged
    numbers = _numbers_of(b)
    assert len(numbers) == 36
    a = analyze_session(str(SAMPLE))  # each file analysed once: the numbers and the tables
    assert _numbers_of(a) == numbers
    assert a.trials_frame().equals(b.trials_frame())
    assert a.curves().equals(b.curves())
    assert a.sensors == b.sensors


@pytest.mark.parametrize("kind", ["samples-chunk-25", "samples-chunk-75", "raw-chunk",
                                  "preview-chunk", "meta-chunk-60", "zeroed-30",
                                  "chunk-compression-name", "chunk-record-length",
                                  "metadata-length-1", "subject-value", "index-channel-id",
                                  "chunk-end-time", "cut-50"])
def test_damaged_demo_keeps_35_trials_with_the_intact_numbers(
        kind: str, demo: tuple[Path, dict[str, tuple[float, ...]]], tmp_path: Path) -> None:
    path, numbers = demo
    damaged = DAMAGES[kind](path, path.read_bytes())
    bad = tmp_path / "damaged.mcap"
    bad.write_bytes(damaged.data)
    info = summarise(open_session(bad))
    assert info["subject"]["id"] == "NOMINAL"
    assert info["protocol"]["name"] == "demo"
    completed = [t["trial_id"] for t in info["trials"] if t["status"] == "completed"]
    got = _numbers(bad)
    fixed = tmp_path / "fixed.mcap"
    recover(bad, fixed)
    assert _numbers(fixed) == got
    for tid, values in got.items():
        assert all(math.isclose(a, b, rel_tol=0, abs_tol=0) or (math.isnan(a) and math.isnan(b))
                   for a, b in zip(values, numbers[tid], strict=True)), tid
    if damaged.cut:
        assert info["truncated"]
        assert set(got) <= set(completed)
        return
    assert info["damaged"]
    assert len(completed) >= 35, info["damage"]
    assert len(got) >= 35
