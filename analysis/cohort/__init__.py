"""A cohort beyond one core: the executor, the per-session cache and task, the trials dataset."""
