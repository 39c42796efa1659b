"""`python -m bench.actor_path`: an actor's CPU per env step, split into the env and the
actor's own path: the policy forward (both actors, alternating as in Algorithm 1), the history
and transition handling of EnvLoop.step, and publishing (stacking `cluster.publish_every` rows
into columns and encoding them for the wire, as ActorService._publish does; the zenoh put
itself is left out). One torch thread, as an actor; thread CPU time, best of alternating rounds.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np
import torch

from common.bus import wire
from common.config import preset
from common.run import builder
from common.run.acting import ActingPolicy, EnvLoop
from services.context import run_schemas


class TimedEnv:
    """Wraps a PomdpEnv's step and reset to add up the thread CPU time spent inside them."""

    def __init__(self, env: Any):
        self.env, self.seconds = env, 0.0
        self._step, self._reset = env.step, env.reset
        env.step, env.reset = self.step, self.reset

    def step(self, action: np.ndarray) -> Any:
        start = time.thread_time()
        out = self._step(action)
        self.seconds += time.thread_time() - start
        return out

    def reset(self, seed: int | None = None) -> Any:
        start = time.thread_time()
        out = self._reset(seed)
        self.seconds += time.thread_time() - start
        return out


def measure(env_id: str = "highway-v0", steps: int = 2000, rounds: int = 3) -> dict[str, Any]:
    torch.set_num_threads(1)
    cfg = preset("bagsac", level="severe", env_id=env_id).validate()
    policy = ActingPolicy.fresh(cfg)
    env = builder.make_actor_env(cfg, 0)
    timed = TimedEnv(env)
    loop = EnvLoop(env, policy, cfg)
    schema = run_schemas(cfg).transitions
    every = cfg.cluster.publish_every
    best: dict[str, float] = {}
    for _ in range(rounds):
        timed.seconds, publish = 0.0, 0.0
        pending: list[dict[str, Any]] = []
        start = time.thread_time()
        for _ in range(steps):
            guided = loop.guiding_turn()
            transition, _ = loop.step()
            transition["policy_version"], transition["guided_step"] = 0, guided
            pending.append(transition)
            if len(pending) >= every:
                p0 = time.thread_time()
                columns = {name: np.stack([np.asarray(r[name]) for r in pending]).astype(spec.dtype)
                           for name, spec in schema.arrays.items()}
                wire.encode(schema, {"sender": "actor-0", "seq": 0, "first_batch": False}, columns)
                publish += time.thread_time() - p0
                pending = []
        total = time.thread_time() - start
        row = {"total_ms": 1e3 * total / steps, "env_ms": 1e3 * timed.seconds / steps,
               "publish_ms": 1e3 * publish / steps}
        row["acting_ms"] = row["total_ms"] - row["env_ms"] - row["publish_ms"]
        row["beyond_env_ms"] = row["total_ms"] - row["env_ms"]
        if not best or row["total_ms"] < best["total_ms"]:
            best = row
    env.close()
    return {"env_id": env_id, "steps": steps, **best}


def describe(r: dict[str, Any]) -> str:
    return (f"{r['env_id']}: {r['total_ms']:.3f} ms of CPU per env step: env {r['env_ms']:.3f}, "
            f"the actor's own path {r['beyond_env_ms']:.3f} (policy and loop "
            f"{r['acting_ms']:.3f}, publishing {r['publish_ms']:.3f})")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m bench.actor_path", description=__doc__)
    parser.add_argument("--env", default="highway-v0")
    args = parser.parse_args()
    row = measure(args.env)
    print(describe(row))
    print(json.dumps(row))
