"""`python -m bench.baselines`: reference returns under the evaluation protocol of the trainers
(same env, POMDP level, eval seeds and episode count) for policies that learn nothing:
`zero` (no acceleration, no steering) and `random` (uniform actions).
"""

from __future__ import annotations

import argparse

import numpy as np

from common.config import preset
from common.run import builder
from common.run.acting import evaluate


class FixedPolicy:
    """Quacks like ActingPolicy.act for `evaluate`."""

    def __init__(self, kind: str, seed: int):
        self.kind, self.rng = kind, np.random.default_rng(seed)

    def act_batch(self, histories, deterministic=False):
        if self.kind == "zero":
            return np.zeros((len(histories), 2), dtype=np.float32)
        return self.rng.uniform(-1, 1, (len(histories), 2)).astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.baselines", description=__doc__)
    parser.add_argument("--env", default="highway-v0")
    parser.add_argument("--level", default="mild")
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--episodes", type=int, default=5)
    args = parser.parse_args()
    cfg = preset("bagsac", level=args.level, env_id=args.env, seed=args.seed).validate()
    cfg.train.eval_episodes = args.episodes
    for kind in ("zero", "random"):
        envs = builder.make_eval_envs(cfg)
        result = evaluate(FixedPolicy(kind, args.seed), envs, cfg, builder.eval_base_seed(cfg))
        for env in envs:
            env.close()
        print(f"{kind:6s} {args.env} {args.level}: mean return {result.mean_return:.1f} "
              f"(std {result.std_return:.1f}, collisions {result.collision_rate:.0%}, "
              f"{args.episodes} episodes)", flush=True)


if __name__ == "__main__":
    main()
