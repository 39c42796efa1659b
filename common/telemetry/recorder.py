"""Rerun telemetry: each process of a run writes `runs/<run_id>/<process>.rrd` with one shared
application id and recording id; `make view` (common.telemetry.view) merges them under the run's blueprint.

Scalars are logged on the `env_step` timeline under a fixed set of entity paths (common.telemetry.blueprint
names and colours them). Rerun 0.41 has no log-scale plot axis, so disagreement is also logged
as log10(u).

`--live URL` also streams to a viewer, on a second stream of the same recording (so the file
keeps its own blueprint, which opens paused). Without a viewer listening at URL the process
warns once and records to its file only; a viewer lost mid-run costs at most a bounded flush
at close, and `close()` never raises.
"""

from __future__ import annotations

import math
import socket
import sys
from collections.abc import Mapping
from pathlib import Path
from time import monotonic
from typing import Any
from urllib.parse import urlsplit

import rerun as rr

from common.algo.guidance import schedule_class
from common.config import RunConfig
from common.telemetry import blueprint as layout

APPLICATION_ID = "bagsac"
TIMELINE = layout.TIMELINE
PROBE_TIMEOUT_S = 1.0  # how long the --live check waits for the viewer's port
LIVE_FLUSH_S = 2.0  # how long close() waits for a live viewer to take the rest
# `scalar_rows` holds rows back until this many are queued or the oldest is this old: one send
# per entity costs about as much for 64 rows as for 8
ROWS_PER_SEND = 64
ROWS_MAX_AGE_S = 0.5


def update_entities(metrics: Mapping[str, float]) -> dict[str, float]:
    """Entity paths of a learner update's metrics: alpha_* under alpha/, the rest under loss/."""
    return {(f"alpha/{k[len('alpha_'):]}" if k.startswith("alpha_") else f"loss/{k}"): v
            for k, v in metrics.items()}


def eval_entities(result) -> dict[str, float]:
    """Entity paths of an evaluation (an `acting.EvalResult`): the mean return with the min and
    max over its episodes, collision rate, speed, jerk."""
    return {"returns/eval": result.mean_return, "returns/eval_min": min(result.returns),
            "returns/eval_max": max(result.returns),
            "eval/collision_rate": result.collision_rate,
            "eval/mean_speed": result.mean_speed, "eval/mean_abs_jerk": result.mean_abs_jerk,
            **{f"eval/spells/{k}": float(v) for k, v in result.spells.items()}}


def guidance_entities(lam: float, u: float | None, calibration: Mapping[str, float],
                      lambda_rows_mean: float | None = None) -> dict[str, float]:
    """lambda_t, log10 u_t with the calibration (u_lo, u_hi or tau) and, once u_lo and u_hi are
    known, the normalised disagreement clip((u - u_lo)/(u_hi - u_lo), 0, 1) of Eq. 5; with a
    per-row schedule, the mean lambda_i of the last minibatch."""
    out = {"guidance/lambda": lam}
    if lambda_rows_mean is not None:
        out["guidance/lambda_rows_mean"] = lambda_rows_mean
    if u is None:
        return out
    out["disagreement/log10_u"] = log10_or_nan(u)
    for key, value in calibration.items():
        out[f"disagreement/log10_{key}"] = log10_or_nan(value)
    lo, hi = calibration.get("u_lo"), calibration.get("u_hi")
    if lo is not None and hi is not None and hi > lo:
        out["guidance/normalised_u"] = min(max((u - lo) / (hi - lo), 0.0), 1.0)
    return out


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


def viewer_listening(url: str, timeout_s: float = PROBE_TIMEOUT_S) -> str | None:
    """None when something accepts TCP connections at the URL's host and port, else why not."""
    parts = urlsplit(url.removeprefix("rerun+"))
    try:
        port = parts.port or 9876
    except ValueError as exc:
        return str(exc)
    try:
        with socket.create_connection((parts.hostname or "127.0.0.1", port), timeout=timeout_s):
            return None
    except OSError as exc:
        return str(exc) or type(exc).__name__


def warn(process: str, text: str) -> None:
    print(f"[{process}] telemetry warning: {text}", file=sys.stderr, flush=True)


class Telemetry:
    """One process's rerun recording file; optionally also streamed to a live viewer.

    With `cfg`, this process also sends the run's blueprint and its static parts (the text
    panel, the lambda_min/lambda_max lines and the warmup marker): the learner and the serial
    trainer do.
    """

    def __init__(self, run_dir: Path, process: str, recording_id: str,
                 cfg: RunConfig | None = None, live_url: str | None = None):
        self.process = process
        self.path = free_path(Path(run_dir), process)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = self._stream(recording_id, rr.FileSink(str(self.path)))
        self.live: rr.RecordingStream | None = None
        if live_url:
            why = viewer_listening(live_url)
            if why is None:
                self.live = self._stream(recording_id, rr.GrpcSink(live_url))
            else:
                warn(process, f"no rerun viewer at {live_url} ({why}); --live is off, "
                              f"the run goes on and records to {self.path}")
        self.streams = [s for s in (self.rec, self.live) if s is not None]
        self.styled: set[str] = set()
        self.queued_rows: list[tuple[int, Mapping[str, float]]] = []
        self.queued_since = 0.0
        if cfg is not None:
            self.rec.send_blueprint(layout.blueprint(cfg, live=False))
            if self.live is not None:
                self.live.send_blueprint(layout.blueprint(cfg, live=True))
            self._log_run_statics(cfg)

    @staticmethod
    def _stream(recording_id: str, sink: Any) -> rr.RecordingStream:
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        rec.set_log_time_enabled(False)
        rec.set_sinks(sink)
        return rec

    def set_time(self, timeline: str, step: int) -> None:
        for stream in self.streams:
            stream.set_time(timeline, sequence=int(step))

    def send_columns(self, entity: str, indexes: list, columns: Any) -> None:
        """Send many rows of one entity at once (rerun's columnar API) on every stream."""
        for stream in self.streams:
            stream.send_columns(entity, indexes, columns)

    def log(self, entity: str, archetype: Any, static: bool = False) -> None:
        """Log one archetype on every stream (at the time set last, or static)."""
        for stream in self.streams:
            stream.log(entity, archetype, static=static)

    def scalars(self, env_step: int, values: dict[str, float]) -> None:
        """Log each `entity: value` at `env_step`; non-finite values are skipped. An entity's
        legend name and colour (common.telemetry.blueprint) go out, static, the first time it is logged."""
        self.set_time(TIMELINE, env_step)
        for entity, value in values.items():
            if value is not None and math.isfinite(value):
                self._style(entity)
                self.log(entity, rr.Scalars(float(value)))

    def scalar_rows(self, rows: list[tuple[int, Mapping[str, float]]]) -> None:
        """`scalars` for many env steps, sent columnar (one send per entity) once ROWS_PER_SEND
        rows are queued or, at a call, the oldest is ROWS_MAX_AGE_S old; `close()` sends the
        rest (rows queued before a pause wait for the next call)."""
        if not self.queued_rows:
            self.queued_since = monotonic()
        self.queued_rows += rows
        if (len(self.queued_rows) >= ROWS_PER_SEND
                or monotonic() - self.queued_since >= ROWS_MAX_AGE_S):
            self.send_rows()

    def send_rows(self) -> None:
        """Send the queued rows now."""
        series: dict[str, tuple[list[int], list[float]]] = {}
        for env_step, values in self.queued_rows:
            for entity, value in values.items():
                if value is not None and math.isfinite(value):
                    steps, points = series.setdefault(entity, ([], []))
                    steps.append(int(env_step))
                    points.append(float(value))
        self.queued_rows = []
        for entity, (steps, points) in series.items():
            self._style(entity)
            self.send_columns(entity, [rr.TimeColumn(TIMELINE, sequence=steps)],
                              rr.Scalars.columns(scalars=points))

    def _style(self, entity: str) -> None:
        """Send an entity's legend name and colour, static, the first time it is logged."""
        if entity not in self.styled:
            self.styled.add(entity)
            style = layout.series_style(entity)
            if style is not None:
                self.log(entity, style, static=True)

    def _log_run_statics(self, cfg: RunConfig) -> None:
        """The text panel; lambda_min and lambda_max as lines over the run and a vertical
        marker at the end of the warmup, for the schedules that have them."""
        g, total = cfg.guidance, cfg.train.total_steps
        schedule = schedule_class(g)
        self.log("about", rr.TextDocument(layout.about_text(cfg), media_type="text/markdown"),
                 static=True)
        if schedule.bounded:
            for step in (0, total):
                self.scalars(step, {"guidance/lambda_min": g.lambda_min,
                                    "guidance/lambda_max": g.lambda_max})
        if schedule.calibrates:
            for value in (0.0, 1.0):  # two values at one step: a vertical line at W
                self.scalars(g.warmup_steps, {"guidance/warmup_end": value})

    def close(self) -> None:
        """Send the queued rows, flush and close every stream; a failure (a lost viewer) is a
        warning, not an error."""
        try:
            self.send_rows()
        except Exception as exc:  # noqa: BLE001 - the run's results matter more
            warn(self.process, f"sending the last rows failed ({exc})")
        for stream, timeout in ((self.live, LIVE_FLUSH_S), (self.rec, 30.0)):
            if stream is None:
                continue
            try:
                stream.flush(timeout_sec=timeout)
            except Exception as exc:  # noqa: BLE001 - the run's results matter more
                warn(self.process, f"flush failed ({exc}); the viewer may lack the end of the run")
            try:
                stream.disconnect()
            except Exception as exc:  # noqa: BLE001
                warn(self.process, f"disconnect failed ({exc})")
