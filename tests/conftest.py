"""Shared test helpers."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest
import torch

from common.config import RunConfig, preset

# Tests that start routers or sessions on fixed loopback ports. `make test` runs two xdist
# workers (--dist loadgroup): these all go to one of them, one at a time, as their ports assume,
# while the other takes the rest.
ON_THE_BUS = pytest.mark.xdist_group("bus")
T = TypeVar("T")


def pytest_configure(config: pytest.Config) -> None:
    """One torch thread in each xdist worker: two workers already fill two cores."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        torch.set_num_threads(1)


def settled(fetch: Callable[[], T], done: Callable[[T], bool], timeout_s: float = 30.0) -> T:
    """`fetch()` once `done` holds for it, or its last value after `timeout_s`: the asserts on
    it then show what differed."""
    deadline = time.monotonic() + timeout_s
    value = fetch()
    while not done(value) and time.monotonic() < deadline:
        time.sleep(0.25)
        value = fetch()
    return value


def drops_of_receivers(statuses: dict[str, dict]) -> dict[str, int]:
    """Payloads the learner and the ensemble have dropped so far, per service, from their
    status replies (0 for a service that did not answer)."""
    return {name: sum(statuses.get(name, {}).get("dropped", {}).values())
            for name in ("learner-0", "ensemble-0")}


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
    """`services.launcher up` for a small, fast bagsac run (no evaluation) on loopback."""
    small = ["sac.learning_starts=64", "sac.batch_size=64", "ensemble.batch_size=64",
             "sac.hidden_size=32", "guidance.warmup_steps=100", "train.eval_episodes=0",
             'env.highway_config={"duration": 8}']
    argv = [sys.executable, "-m", "services.launcher", "up", "--method", "bagsac", "--level",
            "moderate", "--env", "highway-fast-v0", "--seed", str(seed), "--steps", str(steps),
            "--run-id", run_id, "--runs-dir", str(runs), "--port", str(port),
            "--refresh", str(refresh)]
    for item in small:
        argv += ["--set", item]
    return argv


@pytest.fixture
def one_thread():
    """One torch thread, as the learner runs (train.torch_threads = 1); also much the fastest
    here. Restores the thread count after the test."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


def read_rrd_blueprint(path: Path) -> tuple[dict[str, dict], dict]:
    """The blueprint a .rrd carries: view name -> its fields (class, origin, contents query,
    time-axis view range, visible time ranges, scalar-axis range, legend), and the time
    panel's fields."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    fields: dict[str, dict] = {}
    for store in reader.blueprints():
        for chunk in reader.stream(store=store).to_chunks():
            table = chunk.to_record_batch().to_pydict()
            parts = str(chunk.entity_path).strip("/").split("/")
            key = "/".join(parts[:2])
            for column, values in table.items():
                if ":" in column and values and values[-1] is not None:
                    fields.setdefault(key, {})[column.split(":", 1)[1]] = values[-1]
    views = {}
    for key, view in fields.items():
        if key.startswith("view/") and "display_name" in view:
            views[view["display_name"][0]] = {
                "class": view["class_identifier"][0], "origin": view["space_origin"][0],
                "contents": view.get("query"), "view_range": view.get("view_range", [None])[0],
                "time_ranges": view.get("ranges"), "range": view.get("range", [None])[0],
                "legend_visible": view.get("visible", [True])[0], "corner": view.get("corner")}
    return views, fields.get("time_panel", {})
