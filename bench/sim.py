"""`python -m bench.sim`: env steps/s of the raw POMDP env, stock vs accelerated highway-env
(common.env.fastsim), side by side in one process, on highway-v0 and highway-fast-v0.

Each measurement is a PomdpEnv at the severe level driven by a seeded uniform random policy for
a fixed number of steps, resets included. Stock and accelerated alternate for `--rounds` rounds
and each side keeps its best round (the one least disturbed by other load on the machine).
Prints a table with the ratios and writes it to bench-results/sim.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from common.config import preset
from common.env.pomdp import PomdpEnv

OUT = Path("bench-results")


def measure(env_id: str, steps: int, accelerated: bool, seed: int = 0) -> dict[str, Any]:
    """`steps` env steps of a severe-level PomdpEnv under seeded random actions: steps/s."""
    cfg = preset("bagsac", level="severe", env_id=env_id, seed=seed)
    cfg.env.accelerated = accelerated
    env = PomdpEnv(cfg.validate().env, cfg.pomdp, seed)
    rng = np.random.default_rng(seed)
    episodes = 0
    start = time.perf_counter()
    env.reset()
    for _ in range(steps):
        out = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        if out.terminated or out.truncated:
            episodes += 1
            env.reset()
    seconds = time.perf_counter() - start
    env.close()
    return {"env_id": env_id, "accelerated": accelerated, "steps": steps, "episodes": episodes,
            "seconds": seconds, "steps_per_s": steps / seconds}


def compare(env_id: str, steps: int, rounds: int) -> dict[str, Any]:
    """Best-of-`rounds` steps/s of stock and accelerated, measured alternately."""
    best: dict[bool, dict[str, Any]] = {}
    for _ in range(rounds):
        for accelerated in (False, True):
            m = measure(env_id, steps, accelerated)
            if accelerated not in best or m["steps_per_s"] > best[accelerated]["steps_per_s"]:
                best[accelerated] = m
    return {"env_id": env_id, "steps": steps, "rounds": rounds,
            "stock_steps_per_s": best[False]["steps_per_s"],
            "accelerated_steps_per_s": best[True]["steps_per_s"],
            "ratio": best[True]["steps_per_s"] / best[False]["steps_per_s"]}


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.sim", description=__doc__)
    parser.add_argument("--steps", type=int, default=300, help="highway-v0 steps per measurement")
    parser.add_argument("--fast-steps", type=int, default=1500,
                        help="highway-fast-v0 steps per measurement")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    machine = (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
               f"{platform.python_version()}")
    print(f"bench.sim: severe PomdpEnv, seeded random actions, best of {args.rounds} rounds; "
          f"{machine}", flush=True)
    rows = [compare("highway-v0", args.steps, args.rounds),
            compare("highway-fast-v0", args.fast_steps, args.rounds)]
    print("\n| env | steps | stock env steps/s | accelerated env steps/s | speed-up |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['env_id']} | {r['steps']} | {r['stock_steps_per_s']:.1f} | "
              f"{r['accelerated_steps_per_s']:.1f} | {r['ratio']:.2f}x |")
    OUT.mkdir(exist_ok=True)
    (OUT / "sim.json").write_text(json.dumps({"machine": machine, "rows": rows}, indent=2) + "\n")
    print(f"\nwritten to {OUT / 'sim.json'}")


if __name__ == "__main__":
    main()
