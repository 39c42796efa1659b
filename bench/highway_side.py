"""Rollouts of a highway-env scenario under given seeds and actions, step by step, in whatever
environment runs this file: the project's (highway-env 1.12.1, the accelerated simulator) or a
side one with another highway-env release (`make bench-highway-1.8.2`). Imports only gymnasium,
highway-env and numpy, so that it runs where the project does not install.

`python bench/highway_side.py JOB.json OUT.json`: JOB holds env_id, the highway-env config and
episodes (a name, a seed, the actions); OUT the highway-env version and each episode's steps
(observation, reward, terminated, truncated, crashed, speed).
"""

from __future__ import annotations

import json
import sys
from importlib import metadata
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401  (registers the highway-* ids)
import numpy as np

FIELDS = ("obs", "reward", "terminated", "truncated", "crashed", "speed")


def rollout(env: gym.Env, seed: int, actions: list[list[float]]) -> list[dict[str, Any]]:
    """One episode from reset(seed=seed) under `actions`, until it ends or they run out."""
    obs, _ = env.reset(seed=seed)
    steps = []
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
        steps.append({"obs": np.asarray(obs, dtype=float).ravel().tolist(),
                      "reward": float(reward), "terminated": bool(terminated),
                      "truncated": bool(truncated), "crashed": bool(info.get("crashed", False)),
                      "speed": float(info.get("speed", np.nan))})
        if terminated or truncated:
            break
    return steps


def run_job(job: dict[str, Any], make=None) -> dict[str, Any]:
    """Every episode of `job` on an env from `make(env_id, config)` (default stock gym.make)."""
    make = make or (lambda env_id, config: gym.make(env_id, config=config))
    env = make(job["env_id"], job["config"])
    try:
        episodes = {e["name"]: rollout(env, e["seed"], e["actions"]) for e in job["episodes"]}
    finally:
        env.close()
    return {"highway_env": metadata.version("highway-env"), "episodes": episodes}


if __name__ == "__main__":
    with open(sys.argv[1]) as f:
        result = run_job(json.load(f))
    with open(sys.argv[2], "w") as f:
        json.dump(result, f)
