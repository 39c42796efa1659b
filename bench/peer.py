"""The bench's peer row: EnvPool's C++ highway-v0 / highway-fast-v0 on one thread.

Runs in its own environment (`make bench-peer` builds .venv-peer with bench/peer-requirements.txt;
EnvPool is never a dependency of the project): `python bench/peer.py ENV_ID STEPS` prints one
JSON line with env steps/s. One env, batch 1, one thread, policy frequency 5 as this project's
envs, no time limit inside the measurement; seeded uniform random discrete meta-actions (EnvPool
has no continuous action), resets included when an episode ends.
"""

from __future__ import annotations

import json
import sys
import time

import envpool
import numpy as np


def measure(env_id: str, steps: int, seed: int = 0) -> dict:
    env = envpool.make_gymnasium(env_id, num_envs=1, batch_size=1, num_threads=1, seed=seed,
                                 policy_frequency=5)
    rng = np.random.default_rng(seed)
    actions = env.action_space.n
    env.reset()
    episodes = 0
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(rng.integers(actions, size=1))
        episodes += int(terminated[0] or truncated[0])  # EnvPool resets such an env itself
    seconds = time.perf_counter() - start
    return {"env_id": env_id, "steps": steps, "episodes": episodes, "seconds": seconds,
            "steps_per_s": steps / seconds, "envpool": envpool.__version__}


if __name__ == "__main__":
    print(json.dumps(measure(sys.argv[1], int(sys.argv[2]))))
