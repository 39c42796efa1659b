"""Rerun telemetry: each process of a run writes `runs/<run_id>/<process>.rrd` with one shared
application id and recording id, so `rerun runs/<run_id>/*.rrd` opens them as one recording.

Scalars are logged on the `env_step` timeline under a fixed set of entity paths (ENTITY). Rerun
0.41 has no log-scale plot axis, so disagreement is also logged as log10(u).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

APPLICATION_ID = "bagsac"
TIMELINE = "env_step"


def blueprint() -> rrb.Blueprint:
    """The layout of a run: guidance, disagreement, returns, losses, temperatures, throughput."""
    return rrb.Blueprint(
        rrb.Grid(
            rrb.TimeSeriesView(origin="/guidance", name="lambda_t"),
            rrb.TimeSeriesView(origin="/disagreement", name="log10 disagreement u_t, u_lo, u_hi"),
            rrb.TimeSeriesView(origin="/returns", name="episode and eval returns"),
            rrb.TimeSeriesView(origin="/eval", name="eval: collision rate, speed, jerk"),
            rrb.TimeSeriesView(origin="/loss", name="losses"),
            rrb.TimeSeriesView(origin="/alpha", name="entropy temperatures"),
            rrb.TimeSeriesView(origin="/throughput", name="env steps/s, updates/s, policy lag"),
        ),
        collapse_panels=True,
    )


def update_entities(metrics: Mapping[str, float]) -> dict[str, float]:
    """Entity paths of a learner update's metrics: alpha_* under alpha/, the rest under loss/."""
    return {(f"alpha/{k[len('alpha_'):]}" if k.startswith("alpha_") else f"loss/{k}"): v
            for k, v in metrics.items()}


def eval_entities(result) -> dict[str, float]:
    """Entity paths of an evaluation (an `acting.EvalResult`)."""
    return {"returns/eval": result.mean_return, "eval/collision_rate": result.collision_rate,
            "eval/mean_speed": result.mean_speed, "eval/mean_abs_jerk": result.mean_abs_jerk}


def log10_or_nan(x: float) -> float:
    return math.log10(x) if x > 0 else float("nan")


def free_path(run_dir: Path, process: str) -> Path:
    """`<process>.rrd`, or `<process>.<n>.rrd` when a restarted process finds its file taken
    (the earlier file keeps the earlier part of the run; the viewer merges them all)."""
    path, n = run_dir / f"{process}.rrd", 0
    while path.exists():
        n += 1
        path = run_dir / f"{process}.{n}.rrd"
    return path


class Telemetry:
    """One process's rerun recording file; optionally also streamed to a live viewer."""

    def __init__(self, run_dir: Path, process: str, recording_id: str, send_blueprint: bool,
                 live_url: str | None = None):
        self.path = free_path(Path(run_dir), process)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        self.rec.set_log_time_enabled(False)
        sinks: list = [rr.FileSink(str(self.path))]
        if live_url:
            sinks.append(rr.GrpcSink(live_url))
        self.rec.set_sinks(*sinks)
        if send_blueprint:
            self.rec.send_blueprint(blueprint())

    def scalars(self, env_step: int, values: dict[str, float]) -> None:
        """Log each `entity: value` at `env_step`; non-finite values are skipped."""
        self.rec.set_time(TIMELINE, sequence=int(env_step))
        for entity, value in values.items():
            if value is not None and math.isfinite(value):
                self.rec.log(entity, rr.Scalars(float(value)))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
