"""`python -m bench.evaluation`: the CPU time of one evaluation (train.eval_episodes episodes
of the deterministic control actor, the eval actor's job at every eval step), with the episodes
played one at a time on one env against all of them together on one env each, one batched
policy forward per step. Alternating rounds, best of each; the actor is an untrained one of
the preset's shapes.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from common.config import preset
from common.run import builder
from common.run.acting import ActingPolicy, evaluate


def measure(env_id: str = "highway-v0", rounds: int = 3) -> dict:
    torch.set_num_threads(1)  # as the eval actor (train.torch_threads)
    cfg = preset("bagsac", level="severe", env_id=env_id).validate()
    torch.manual_seed(0)
    policy, envs = ActingPolicy.fresh(cfg), builder.make_eval_envs(cfg)
    best = {"one_at_a_time": float("inf"), "batched": float("inf")}
    steps = 0
    for _ in range(rounds):
        for name, pool in (("one_at_a_time", envs[:1]), ("batched", envs)):
            start = time.process_time()
            result = evaluate(policy, pool, cfg, builder.eval_base_seed(cfg))
            best[name] = min(best[name], time.process_time() - start)
            steps = round(result.mean_length * cfg.train.eval_episodes)
    for env in envs:
        env.close()
    return {"env_id": env_id, "episodes": cfg.train.eval_episodes, "env_steps": steps,
            "one_at_a_time_cpu_s": best["one_at_a_time"], "batched_cpu_s": best["batched"],
            "ratio": best["batched"] / best["one_at_a_time"]}


def describe(r: dict) -> str:
    return (f"{r['env_id']}: one evaluation ({r['episodes']} episodes, {r['env_steps']} env "
            f"steps) {r['one_at_a_time_cpu_s']:.2f} s CPU one at a time, "
            f"{r['batched_cpu_s']:.2f} s batched (x{r['ratio']:.2f})")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m bench.evaluation", description=__doc__)
    parser.add_argument("--env", default="highway-v0")
    args = parser.parse_args()
    row = measure(args.env)
    print(describe(row))
    print(json.dumps(row))
