"""The cohort's trials as one Parquet dataset, partitioned by subject (Hive layout:
``trials/subject=S01/part-0.parquet``), so that pandas, polars, R or DuckDB read the whole
cohort in one call.

Every row is one trial of one session: the columns of that session's ``trials.csv``, after
``subject``, ``session`` (the session file's id), ``protocol`` and ``source`` (the file's
name). The folder is written beside itself and swapped in whole, so a subject that left the
cohort leaves no partition behind.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: The columns put before the trials.csv columns.
KEYS = ("subject", "session", "protocol", "source")


def cohort_trials(analyses: Sequence[Any]) -> Any:
    """One pandas frame of every trial of every (unmerged) session analysis."""
    import pandas as pd

    frames = []
    for an in analyses:
        df = an.trials_frame()
        meta = an.metadata.get("session", {})
        keys = {"subject": an.subject, "session": str(meta.get("session_id", "")),
                "protocol": an.protocol, "source": Path(an.sources[0]).name}
        for i, (k, v) in enumerate(keys.items()):
            df.insert(i, k, v)
        frames.append(df)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=KEYS)


def write_trials_dataset(analyses: Sequence[Any], target: Path) -> Path:
    """Write the dataset into the folder ``target`` (replacing it whole); returns ``target``."""
    import pyarrow as pa
    import pyarrow.dataset as pads

    table = pa.Table.from_pandas(cohort_trials(analyses), preserve_index=False)
    tmp = target.with_name(target.name + ".partial")
    old = target.with_name(target.name + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        pads.write_dataset(table, tmp, format="parquet", partitioning=["subject"],
                           partitioning_flavor="hive", basename_template="part-{i}.parquet",
                           existing_data_behavior="overwrite_or_ignore")
        shutil.rmtree(old, ignore_errors=True)
        if target.exists():
            target.rename(old)
        tmp.rename(target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)
    return target
