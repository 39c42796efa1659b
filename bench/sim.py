"""`python -m bench.sim`: env steps/s of the raw POMDP env on stock highway-env, the numpy
accelerated simulator and the compiled one (common.env.fastsim), side by side in one process,
on highway-v0 and highway-fast-v0, beside EnvPool's C++ highway envs as a peer.

Each measurement is a PomdpEnv at the severe level driven by a seeded uniform random policy for
a fixed number of steps, resets included. The simulators alternate for `--rounds` rounds and
each keeps its best round (the one least disturbed by other load on the machine). The peer
(bench/peer.py, in .venv-peer from `make bench-peer`) runs in the same rounds; without it its
row says how to get it.

The peer is not the same workload: EnvPool steps discrete meta-actions (an MDPVehicle's speed
and lane controller) and returns the clean Kinematics matrix, while these envs step continuous
actions on a kinematic Vehicle and add the POMDP layer (noise, occlusion, the K-step history).
Prints a table with the ratios and writes it to bench-results/sim.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

from common.config import preset
from common.env.pomdp import PomdpEnv

OUT = Path("bench-results")
PEER_PYTHON = Path(".venv-peer/bin/python")
PEER_SCRIPT = Path(__file__).with_name("peer.py")
# (env.accelerated, env.compiled) of each simulator measured
SIMULATORS = {"stock": (False, False), "numpy": (True, False), "compiled": (True, True)}


def measure(env_id: str, steps: int, simulator: str, seed: int = 0) -> dict[str, Any]:
    """`steps` env steps of a severe-level PomdpEnv under seeded random actions: steps/s."""
    cfg = preset("bagsac", level="severe", env_id=env_id, seed=seed)
    cfg.env.accelerated, cfg.env.compiled = SIMULATORS[simulator]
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
    return {"env_id": env_id, "simulator": simulator, "steps": steps, "episodes": episodes,
            "seconds": seconds, "steps_per_s": steps / seconds}


def measure_peer(env_id: str, steps: int) -> dict[str, Any] | None:
    """The peer's steps/s for the same number of steps, or None where it is not installed."""
    if not PEER_PYTHON.exists():
        return None
    out = subprocess.run([str(PEER_PYTHON), str(PEER_SCRIPT), env_id, str(steps)],
                         capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise RuntimeError(f"bench peer failed: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout)


def compare(env_id: str, steps: int, rounds: int, stock_steps: int | None = None
            ) -> dict[str, Any]:
    """Best-of-`rounds` steps/s of every simulator and the peer, measured alternately.
    `stock_steps`: fewer steps for stock highway-env, which is much slower."""
    best: dict[str, float] = {}
    peer: dict[str, Any] | None = None
    for _ in range(rounds):
        for simulator in SIMULATORS:
            n = stock_steps if simulator == "stock" and stock_steps else steps
            rate = measure(env_id, n, simulator)["steps_per_s"]
            best[simulator] = max(best.get(simulator, 0.0), rate)
        p = measure_peer(env_id, steps)
        if p is not None and (peer is None or p["steps_per_s"] > peer["steps_per_s"]):
            peer = p
    row = {"env_id": env_id, "steps": steps, "stock_steps": stock_steps or steps,
           "rounds": rounds, "stock_steps_per_s": best["stock"],
           "numpy_steps_per_s": best["numpy"], "compiled_steps_per_s": best["compiled"],
           # the fastest accelerated simulator, under the key earlier bench files used
           "accelerated_steps_per_s": best["compiled"],
           "ratio": best["compiled"] / best["stock"],
           "compiled_over_numpy": best["compiled"] / best["numpy"]}
    if peer is not None:
        row.update(peer_steps_per_s=peer["steps_per_s"], peer=f"EnvPool {peer['envpool']}",
                   compiled_over_peer=best["compiled"] / peer["steps_per_s"])
    return row


def describe(r: dict[str, Any]) -> str:
    """One line per env for the bench's log."""
    peer = (f"; EnvPool {r['peer_steps_per_s']:7.0f} (compiled x{r['compiled_over_peer']:.2f} of "
            f"it)" if "peer_steps_per_s" in r else "; EnvPool: not installed (make bench-peer)")
    return (f"{r['env_id']:16s} stock {r['stock_steps_per_s']:6.1f}  numpy "
            f"{r['numpy_steps_per_s']:6.1f}  compiled {r['compiled_steps_per_s']:7.1f} env steps/s"
            f" (x{r['ratio']:.0f} stock, x{r['compiled_over_numpy']:.1f} numpy){peer}")


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.sim", description=__doc__)
    parser.add_argument("--steps", type=int, default=3000, help="steps per measurement")
    parser.add_argument("--stock-steps", type=int, default=300,
                        help="steps per stock highway-env measurement")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    machine = (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
               f"{platform.python_version()}")
    print(f"bench.sim: severe PomdpEnv, seeded random actions, best of {args.rounds} rounds; "
          f"{machine}", flush=True)
    rows = [compare(env_id, args.steps, args.rounds, args.stock_steps)
            for env_id in ("highway-v0", "highway-fast-v0")]
    for r in rows:
        print(describe(r))
    OUT.mkdir(exist_ok=True)
    (OUT / "sim.json").write_text(json.dumps({"machine": machine, "rows": rows}, indent=2) + "\n")
    print(f"\nwritten to {OUT / 'sim.json'}")


if __name__ == "__main__":
    main()
