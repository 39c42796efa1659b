"""Shared test helpers."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from common.config import RunConfig, preset


def read_rrd_scalars(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """entity path -> (env_step array, value array), read back from a real .rrd file."""
    from rerun.chunk import RrdReader

    series: dict[str, tuple[list, list]] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        table = chunk.to_record_batch().to_pydict()
        if "Scalars:scalars" not in table or "env_step" not in table:
            continue
        steps, values = series.setdefault(str(chunk.entity_path), ([], []))
        steps.extend(table["env_step"])
        values.extend(v[0] for v in table["Scalars:scalars"])
    out = {}
    for entity, (steps, values) in series.items():
        order = np.argsort(steps, kind="stable")
        out[entity] = (np.asarray(steps)[order], np.asarray(values, dtype=np.float64)[order])
    return out


def small_config(method: str, tmp_path: Path, steps: int = 400, **overrides) -> RunConfig:
    """A fast highway-fast-v0 config for tests: short warmup and eval, small buffers."""
    cfg = preset(method, level="mild", env_id="highway-fast-v0", seed=7, total_steps=steps)
    cfg.run_id = f"test-{method}"
    cfg.runs_dir = str(tmp_path)
    cfg.sac.learning_starts = cfg.sac.batch_size = 64
    cfg.ensemble.batch_size = 64
    cfg.sac.hidden_size = 32
    cfg.guidance.warmup_steps = 150
    cfg.train.eval_every = 200
    cfg.train.eval_episodes = 1
    cfg.train.progress_every = 10_000
    for dotted, value in overrides.items():
        section, name = dotted.split("__")
        setattr(getattr(cfg, section), name, value)
    return cfg.validate()


def cluster_up_argv(runs: Path, run_id: str, port: int, steps: int, seed: int,
                    refresh: float) -> list[str]:
    """`services.cluster up` for a small, fast bagsac run (no evaluation) on loopback."""
    small = ["sac.learning_starts=64", "sac.batch_size=64", "ensemble.batch_size=64",
             "sac.hidden_size=32", "guidance.warmup_steps=100", "train.eval_episodes=0",
             'env.highway_config={"duration": 8}']
    argv = [sys.executable, "-m", "services.cluster", "up", "--method", "bagsac", "--level",
            "moderate", "--env", "highway-fast-v0", "--seed", str(seed), "--steps", str(steps),
            "--run-id", run_id, "--runs-dir", str(runs), "--port", str(port),
            "--refresh", str(refresh)]
    for item in small:
        argv += ["--set", item]
    return argv


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
