"""The cost of each part of one env step, measured in isolation on one thread, and the
throughput limit they set on a machine: `cpus / (env step + updates per step x update +
ensemble step)` env steps/s, the most a cluster can reach when every core is busy with useful
work and nothing else (no transport, no waiting); and, since the learner is one process, at
most one core's worth of updates: `1 / (updates per step x update)`.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
import torch

from common.algo.ensemble import DisagreementEnsemble
from common.algo.gsac import to_tensors
from common.algo.replay import ReplayBuffer
from common.algo.transitions import replay_columns
from common.config import RunConfig
from common.env.pomdp import PomdpEnv
from common.run.acting import ActingPolicy, EnvLoop
from common.run.builder import make_training_learner


def _seconds_each(fn, repeats: int) -> float:
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def measure_costs(cfg: RunConfig, env_steps: int = 400, updates: int = 200,
                  rounds: int = 5) -> dict[str, float]:
    """Seconds per env step (acting included), per update and per ensemble step for `cfg`:
    each the median over `rounds` interleaved blocks (env steps, updates, ensemble steps, then
    again), so that a burst of load on a shared machine moves one block, not one cost."""
    torch.manual_seed(0)
    torch.set_num_threads(1)
    loop = EnvLoop(PomdpEnv(cfg.env, cfg.pomdp, 0), ActingPolicy.fresh(cfg), cfg)
    replay = ReplayBuffer(max(env_steps, cfg.sac.batch_size), replay_columns(cfg), 0)
    rows: list[dict] = []

    def env_step() -> None:
        transition, _ = loop.step()
        replay.add(transition)
        rows.append(transition)

    while replay.size < cfg.sac.batch_size:  # enough rows to sample a first minibatch
        env_step()
    learner = make_training_learner(cfg)
    parts = {"env_step_s": (env_step, env_steps),
             "update_s": (lambda: learner.update(to_tensors(replay.sample(cfg.sac.batch_size)),
                                                 0.1), updates)}
    if cfg.ensemble.enabled:
        ensemble = DisagreementEnsemble(cfg, 0)
        ensemble.observe({k: np.asarray([r[k] for r in rows], dtype=np.float32) for k in rows[0]})
        single = {k: np.asarray(v, dtype=np.float32)[None] for k, v in rows[0].items()}

        def ensemble_step() -> None:
            ensemble.observe(single)
            ensemble.train_step()
        parts["ensemble_step_s"] = (ensemble_step, updates)
    samples: dict[str, list[float]] = {name: [] for name in parts}
    for _ in range(rounds):
        for name, (fn, total) in parts.items():
            samples[name].append(_seconds_each(fn, max(total // rounds, 1)))
    loop.env.close()
    costs = {name: statistics.median(values) for name, values in samples.items()}
    costs.setdefault("ensemble_step_s", 0.0)
    return costs


def least(*measured: dict[str, float]) -> dict[str, float]:
    """Each part's least cost over measurements taken minutes apart: load on a shared machine
    only ever adds time, so the least is the one a slow minute did not inflate."""
    return {name: min(m[name] for m in measured) for name in measured[0]}


def limit(costs: dict[str, float], updates_per_step: float, cpus: int) -> tuple[float, str]:
    """Env steps/s when `cpus` cores do nothing but env steps, updates and ensemble steps, and
    what sets it: all the cores, or the one core of the learner."""
    per_step = costs["env_step_s"] + updates_per_step * costs["update_s"] + costs["ensemble_step_s"]
    all_cores = cpus / per_step
    one_learner = 1.0 / (updates_per_step * costs["update_s"])
    if one_learner < all_cores:
        return one_learner, "the learner's one core"
    return all_cores, f"{cpus} CPUs"
