"""The cost of TensorBoard's event files per step record: `MetricsWriter` writing a bagsac
run's step records with and without them, interleaved rounds in one process."""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from common.telemetry import tensorboard
from common.telemetry.metrics import MetricsWriter

RECORD = {"lambda": 0.12, "u": 0.05, "updates": 1000, "u_lo": 0.01, "u_hi": 0.3,
          "critic_loss": 1.2, "q_mean": 30.0, "guiding_loss": -3.0, "alpha_guiding": 0.1,
          "distill_gap": 0.2, "control_loss": -2.0, "alpha_control": 0.1, "control_entropy": 1.5,
          "distill_loss": 0.01, "ensemble_loss": 0.02}


def per_record_us(events: bool, records: int, every: int) -> float:
    saved, tensorboard.STEP_EVERY = tensorboard.STEP_EVERY, every
    try:
        with tempfile.TemporaryDirectory() as tmp:
            writer = MetricsWriter(Path(tmp) / "metrics.jsonl", tensorboard=events)
            start = time.perf_counter()
            for step in range(records):
                writer.write("step", step, **RECORD)
            writer.close()
            return (time.perf_counter() - start) / records * 1e6
    finally:
        tensorboard.STEP_EVERY = saved


def measure(records: int = 20_000, rounds: int = 3) -> dict[str, Any]:
    cases = {"none": (False, 1), "every record": (True, 1),
             f"every {tensorboard.STEP_EVERY} steps": (True, tensorboard.STEP_EVERY)}
    samples: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(rounds):
        for name, (events, every) in cases.items():
            samples[name].append(per_record_us(events, records, every))
    return {"records": records, "us_per_record": {k: statistics.median(v) for k, v in samples.items()},
            "samples": samples}


def describe(r: dict[str, Any]) -> str:
    return "step records, µs each (median): " + ", ".join(
        f"event files {name} {us:.0f}" for name, us in r["us_per_record"].items())
