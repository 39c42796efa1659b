"""Running a run: building components from a config, the acting and evaluation loops,
checkpoints, the run directory and its summary, fault checks and process priorities."""
