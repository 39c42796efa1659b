"""One reader for both run layouts: a full run directory (`runs/<id>/`, metrics.jsonl) and its
compact export (`results/<id>/`, see experiments.export). Both give the same `Run`.

A run is finished when it has a summary.json, failed when that summary says
`"status": "failed"`. Its lambda activity (steps with lambda_t > lambda_min + 0.01) comes from
every step record: exact in serial runs (one record per env step); cluster runs log every
`train.log_every` updates, so their active-record count is scaled to the run's length.
"""

from __future__ import annotations

import json
import math
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.config import RunConfig, config_differences, from_saved, lookup, preset
from common.run import provenance
from common.telemetry.metrics import read_metrics
from experiments.collapse import ACTIVE_MARGIN, Collapse, collapse

LAST_N = 5
# lambda_rows_mean: per-row guidance's mean lambda_i of a minibatch (absent from older traces)
TRACE_COLUMNS = ("env_step", "lambda", "u", "u_lo", "u_hi", "lambda_rows_mean")
META, EVALS, TRACE = "meta.json", "evals.jsonl", "trace.csv"
ONSETS = "onsets.json"  # common.run.onsets, written by the ensemble (or serial trainer)
TRANSFER = "transfer.json"  # experiments.transfer: the policy scored at every level
# fields that never make a run a variant of its method
NOT_A_VARIANT = {"run_id", "repeat", "method", "runs_dir", "pomdp.level", "env.env_id", "train.seed",
                 "train.total_steps", "train.progress_every", "train.torch_threads",
                 "train.eval_every", "train.eval_episodes", "train.log_every", "env.accelerated",
                 "env.compiled"}
CLUSTER_FIELDS_PREFIX = "cluster."


@dataclass(frozen=True)
class LambdaActivity:
    """Steps with lambda_t > lambda_min + 0.01: `count` of the run's steps, `share` of them.

    `scaled`: a cluster run, whose `active_records` of `records` step records each stand for
    total_steps / records env steps; otherwise (serial) one record per step, `count` exact.
    """

    count: float
    share: float
    active_records: int
    records: int
    scaled: bool


def lambda_activity(lambdas: np.ndarray, lambda_min: float, total_steps: int,
                    serial: bool) -> LambdaActivity | None:
    """The activity of one run's full sequence of step-record lambdas (None without records)."""
    if len(lambdas) == 0:
        return None
    active = int(np.sum(lambdas > lambda_min + ACTIVE_MARGIN))
    share = active / len(lambdas)
    count = float(active) if serial else active * total_steps / len(lambdas)
    return LambdaActivity(count, share, active, len(lambdas), not serial)


@dataclass
class Run:
    """One run read back from either layout."""

    run_id: str
    cfg: RunConfig
    evals: list[dict[str, Any]]
    trace: np.ndarray  # (n, len(TRACE_COLUMNS)), NaN where a record has no value
    activity: LambdaActivity | None
    made: float  # when the run started (its config file's mtime)
    summary: dict[str, Any] = field(default_factory=dict)  # summary.json, {} while unfinished
    ignored: tuple[str, ...] = ()  # config fields of an older version, no longer known: ignored
    onsets: dict[str, Any] = field(default_factory=dict)  # onsets.json (blind spells), {} if none
    provenance: dict[str, Any] = field(default_factory=dict)  # provenance.json, {} if none (older)
    collapse: Collapse | None = None  # lambda_t's collapse after the warmup (calibrated schedules)
    transfer: dict[str, Any] = field(default_factory=dict)  # transfer.json, {} if not scored

    @property
    def method(self) -> str:
        return self.cfg.method

    @property
    def level(self) -> str:
        return self.cfg.pomdp.level

    @property
    def seed(self) -> int:
        return self.cfg.train.seed

    @property
    def mode(self) -> str:
        """serial or cluster: from provenance.json, else (older runs) cluster where the summary
        has the cluster's policy lag."""
        if self.provenance.get("mode") in provenance.MODES:
            return self.provenance["mode"]
        return "cluster" if "policy_lag" in self.summary else "serial"

    @property
    def code(self) -> str:
        """The short commit that made the run (common.run.provenance.code_label)."""
        return provenance.code_label(self.provenance)

    @property
    def repeat(self) -> str:
        """The repeat tag of a run made again beside an existing cell ("" for the first)."""
        return self.cfg.repeat

    @property
    def cohort(self) -> tuple[str, str]:
        """(mode, repeat): runs of one cell are compared within a cohort, set beside each other
        across cohorts."""
        return self.mode, self.repeat

    @property
    def policy_lag(self) -> float:
        """Mean updates between the acting policy and the learner's: 0 in a serial run."""
        return float(self.summary.get("policy_lag") or 0.0)

    @property
    def finished(self) -> bool:
        return bool(self.summary)

    @property
    def failed(self) -> bool:
        return self.summary.get("status") == "failed"

    def usable(self, partial: bool = False) -> bool:
        """Reportable: not failed, has evaluations, and finished unless `partial`."""
        return not self.failed and bool(self.evals) and (partial or self.finished)

    @property
    def variant(self) -> tuple[tuple[str, Any], ...]:
        """The config fields that differ from the method's preset (ablation settings)."""
        cfg = self.cfg
        base = preset(cfg.method, cfg.pomdp.level, cfg.env.env_id, cfg.train.seed,
                      cfg.train.total_steps)
        mine = cfg.to_dict()
        diffs = [d for d in config_differences(mine, base.to_dict())
                 if d not in NOT_A_VARIANT and not d.startswith(CLUSTER_FIELDS_PREFIX)]
        return tuple((d, lookup(mine, d)) for d in diffs)

    @property
    def setting(self) -> tuple[str, int, int, int]:
        """What runs must share to be compared: env, length and evaluation protocol."""
        tr = self.cfg.train
        return self.cfg.env.env_id, tr.total_steps, tr.eval_every, tr.eval_episodes

    def last(self, key: str) -> list[float]:
        return [float(e[key]) for e in self.evals[-LAST_N:] if e.get(key) is not None]

    @property
    def score(self) -> float | None:
        values = self.last("mean_return")
        return float(np.mean(values)) if values else None

    @property
    def within_std(self) -> float | None:
        values = self.last("mean_return")
        return float(np.std(values)) if values else None

    def column(self, name: str) -> np.ndarray:
        """(m, 2): env_step and one trace column, rows without a value dropped."""
        data = self.trace[:, [0, TRACE_COLUMNS.index(name)]]
        return data[np.isfinite(data[:, 1])]


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _load_full(run_dir: Path, cfg: RunConfig) -> Run:
    evals, rows = [], []
    metrics = run_dir / "metrics.jsonl"
    for r in read_metrics(metrics) if metrics.exists() else ():
        if r.get("kind") == "eval":
            evals.append(r)
        elif r.get("kind") == "step":
            rows.append([_number(r.get(c)) for c in TRACE_COLUMNS])
    evals.sort(key=lambda e: e["env_step"])
    trace = np.asarray(rows, dtype=float).reshape(-1, len(TRACE_COLUMNS))
    activity = lambda_activity(trace[:, 1], cfg.guidance.lambda_min, cfg.train.total_steps,
                               serial=(run_dir / "serial.rrd").exists())
    run = Run(run_dir.name, cfg, evals, trace, activity,
              (run_dir / "config.json").stat().st_mtime, _read_json(run_dir / "summary.json"))
    run.collapse = collapse(run.column("lambda"), cfg.guidance)
    return run


def read_trace(path: Path) -> np.ndarray:
    """An exported trace.csv (experiments.export) as TRACE_COLUMNS, by its header: an empty cell
    repeats the one above; a column the file lacks (an older export) is NaN."""
    header, *lines = path.read_text().splitlines()
    names = header.split(",")
    rows, above = [], [math.nan] * len(names)
    for line in lines:
        above = [float(x) if x else a for x, a in zip(line.split(","), above)]
        rows.append(above)
    table = np.asarray(rows, dtype=float).reshape(-1, len(names))
    return np.stack([table[:, names.index(c)] if c in names else np.full(len(table), np.nan)
                     for c in TRACE_COLUMNS], axis=1)


def _load_compact(run_dir: Path, cfg: RunConfig, meta: dict[str, Any]) -> Run:
    evals = [json.loads(line) for line in (run_dir / EVALS).read_text().splitlines() if line]
    trace = read_trace(run_dir / TRACE)
    activity = LambdaActivity(**meta["lambda_activity"]) if meta.get("lambda_activity") else None
    run = Run(run_dir.name, cfg, evals, trace, activity, meta["made"],
              _read_json(run_dir / "summary.json"))
    stored = meta.get("collapse")  # absent from older exports: from the sampled rows instead
    run.collapse = Collapse(**stored) if stored else collapse(run.column("lambda"), cfg.guidance)
    return run


class UnreadableRun(Exception):
    """A run directory that cannot be read back; the message says why."""


def load_run(run_dir: Path) -> Run:
    """The run in `run_dir`, either layout, from a config of any version (fields removed since
    are ignored and listed in `Run.ignored`); UnreadableRun with the reason otherwise."""
    try:
        cfg, ignored = from_saved(json.loads((run_dir / "config.json").read_text()))
    except OSError as exc:
        raise UnreadableRun(f"no readable config.json ({exc.strerror})") from None
    except ValueError as exc:  # not JSON, or a ConfigError naming the field
        raise UnreadableRun(f"config.json: {exc}") from None
    meta = _read_json(run_dir / META)
    try:
        run = _load_compact(run_dir, cfg, meta) if meta else _load_full(run_dir, cfg)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UnreadableRun(f"{type(exc).__name__}: {exc}") from None
    run.ignored = tuple(ignored)
    run.onsets = _read_json(run_dir / ONSETS)
    run.transfer = _read_json(run_dir / TRANSFER)
    run.provenance = provenance.read(run_dir)
    return run


def scan(root: Path) -> list[Run]:
    """Every run directly under `root` (either layout; hidden directories and directories
    without a config.json, such as report/, skipped), by run id. A run that cannot be read is
    named on stderr with the reason; fields an older config held are reported once."""
    dirs = sorted(d for d in root.iterdir() if d.is_dir() and not d.name.startswith(".")
                  and (d / "config.json").exists()) if root.exists() else []
    runs, ignored = [], Counter()
    for d in dirs:
        try:
            run = load_run(d)
        except UnreadableRun as exc:
            print(f"not read: {d}: {exc}", file=sys.stderr)
            continue
        runs.append(run)
        ignored.update(run.ignored)
    for name, count in sorted(ignored.items()):
        print(f"ignored: {name}, no longer a config field, in {count} run(s)", file=sys.stderr)
    return runs


def load_runs(root: Path, partial: bool = False) -> list[Run]:
    """The reportable runs under `root` (see `Run.usable`)."""
    return [r for r in scan(root) if r.usable(partial)]
