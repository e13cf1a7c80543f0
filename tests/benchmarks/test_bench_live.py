"""Live dashboard logging cost at 4 x 1.6 kHz, against the 5 % of one core budget (issue 6).

CPU time is the whole process's (rerun's batcher and file-writer threads included), from the
first item to the end of the final flush, divided by the span of data fed, for the dashboard
alone and with the archive stream of ``--live-save`` too. Baseline, in the same run: the naive
per-row ``rr.log`` of every full-rate sample.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np
import rerun as rr

from daq.cli.live import lockin_estimator
from daq.live import Dashboard
from daq.live.sinks import archive_recording
from daq.stream import SampleBatch, StreamItem
from tests.daq.test_live import SynthTrial, synth_stream

BUDGET = 0.05
REPEATS = 3


def _items(seconds_of_trials: int) -> tuple[list[StreamItem], float]:
    trials = [SynthTrial("a0", 1.0 + 0.5 * i, 1, 1.2, 0.9) for i in range(seconds_of_trials)]
    items = list(synth_stream(trials, hold_s=10.0))
    span_s = max(int(i.t_ns[-1]) for i in items if isinstance(i, SampleBatch)) * 1e-9
    return items, span_s


def _dashboard_cpu(items: list[StreamItem], path: Path, *, archive: bool = False) -> float:
    """CPU time of the dashboard; ``archive``: also an .rrd file on its own stream (--live-save).

    A file sink stands in for the viewer (there is none in CI).
    """
    rec = rr.RecordingStream("wbv-bench")
    rec.set_sinks(rr.FileSink(str(path)))
    arc = None
    if archive:
        arc = archive_recording("wbv-bench", rec.get_recording_id())
        arc.set_sinks(rr.FileSink(str(path.with_suffix(".archive.rrd"))))
    start = time.process_time()
    dash = Dashboard(rec, archive=arc, estimate=lockin_estimator(), postures=["a0"])
    for item in items:
        dash(item)
    dash.close()
    return time.process_time() - start


def _per_row_cpu(items: list[SampleBatch], path: Path) -> float:
    rec = rr.RecordingStream("wbv-bench-naive")
    rec.set_sinks(rr.FileSink(str(path)))
    start = time.process_time()
    for item in items:
        for t, z in zip(item.t_ns, item.columns["az"], strict=True):
            rec.set_time("time", duration=np.timedelta64(int(t), "ns"))
            rec.log(f"/accel/{item.placement}", rr.Scalars(float(z)))
    rec.flush(timeout_sec=30.0)
    rec.disconnect()
    return time.process_time() - start


def test_bench_live_logging_cost(tmp_path: Path) -> None:
    items, span_s = _items(4)  # 4 trials of 13.5 s: ~55 s of data
    assert span_s > 50
    dash = [_dashboard_cpu(items, tmp_path / f"d{i}.rrd") / span_s for i in range(REPEATS)]
    both = [_dashboard_cpu(items, tmp_path / f"b{i}.rrd", archive=True) / span_s
            for i in range(REPEATS)]
    short = [i for i in items if isinstance(i, SampleBatch) and int(i.t_ns[-1]) < 3_000_000_000]
    short_span_s = max(int(i.t_ns[-1]) for i in short) * 1e-9
    naive = [_per_row_cpu(short, tmp_path / f"n{i}.rrd") / short_span_s for i in range(REPEATS)]
    d, n, b = statistics.median(dash), statistics.median(naive), statistics.median(both)
    print(f"\nlive dashboard at 4 x 1.6 kHz: {100 * d:.2f} % of one core "
          f"(median of {REPEATS}, {span_s:.0f} s of data); budget {100 * BUDGET:.0f} %: "
          f"{d / BUDGET:.2f} x budget")
    print(f"with --live-save too (a second, archive stream): {100 * b:.2f} % of one core "
          f"({b / BUDGET:.2f} x budget)")
    print(f"baseline per-row rr.log: {100 * n:.1f} % of one core; dashboard costs "
          f"{d / n:.3f} x the baseline ({n / d:.0f} x cheaper)")
    assert d < BUDGET
    assert b < BUDGET
