"""`make bench-highway-1.8.2`: the paper's highway-env (1.8.2, stock, in .venv-highway182)
against this project's simulator (the accelerated one, which mirrors highway-env 1.12.1 bit for
bit) on the same seeds and actions: identical, or the first step and field where they part;
and the returns of the zero-action and the seeded uniform random policy under both.

Writes bench-results/highway-1.8.2.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from bench.highway_side import FIELDS, run_job
from bench.throughput import OUT
from common.config import preset
from common.env.fastsim import make_env
from common.env.pomdp import highway_config

ROOT = Path(__file__).resolve().parent.parent
SIDE_PYTHON = ROOT / ".venv-highway182" / "bin" / "python"
MAX_STEPS = 300  # above highway-v0's 200-step episodes (40 s at 5 Hz)


def job(env_id: str, seeds: list[int]) -> dict[str, Any]:
    """The rollouts both sides run: per seed the zero action and seeded uniform random ones."""
    cfg = preset("sac", env_id=env_id)
    episodes = []
    for seed in seeds:
        random = np.random.default_rng(seed).uniform(-1, 1, (MAX_STEPS, 2)).round(6)
        episodes += [{"name": f"zero-s{seed}", "seed": seed, "actions": [[0.0, 0.0]] * MAX_STEPS},
                     {"name": f"random-s{seed}", "seed": seed, "actions": random.tolist()}]
    return {"env_id": env_id, "config": highway_config(cfg.env), "episodes": episodes}


def first_difference(a: list[dict], b: list[dict]) -> dict[str, Any] | None:
    """The first step and field where two rollouts of one episode differ (None: identical)."""
    for step, (x, y) in enumerate(zip(a, b)):
        for name in FIELDS:
            if not np.array_equal(np.asarray(x[name]), np.asarray(y[name]), equal_nan=True):
                return {"step": step, "field": name, "ours": y[name], "theirs": x[name]}
    if len(a) != len(b):
        return {"step": min(len(a), len(b)), "field": "episode length",
                "ours": len(b), "theirs": len(a)}
    return None


def compare(theirs: dict[str, Any], ours: dict[str, Any]) -> dict[str, Any]:
    rows = {}
    for name, steps in theirs["episodes"].items():
        mine = ours["episodes"][name]
        rows[name] = {"first_difference": first_difference(steps, mine),
                      "return_theirs": sum(s["reward"] for s in steps),
                      "return_ours": sum(s["reward"] for s in mine),
                      "steps_theirs": len(steps), "steps_ours": len(mine),
                      "crashed_theirs": any(s["crashed"] for s in steps),
                      "crashed_ours": any(s["crashed"] for s in mine)}
    by_policy = {}
    for policy in ("zero", "random"):
        picked = [r for n, r in rows.items() if n.startswith(policy + "-")]
        by_policy[policy] = {side: float(np.mean([r[f"return_{side}"] for r in picked]))
                             for side in ("theirs", "ours")}
    return {"versions": {"theirs": theirs["highway_env"], "ours": ours["highway_env"]},
            "episodes": rows, "mean_return": by_policy,
            "identical": all(r["first_difference"] is None for r in rows.values())}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.highway_versions", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="highway-v0")
    parser.add_argument("--seeds", type=int, nargs="+", default=[42, 123, 7, 3, 11])
    args = parser.parse_args(argv)
    if not SIDE_PYTHON.exists():
        parser.error(f"no side environment at {SIDE_PYTHON.parent.parent}: "
                     "make bench-highway-1.8.2 builds it")
    spec = job(args.env, args.seeds)
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "job.json").write_text(json.dumps(spec))
        subprocess.run([str(SIDE_PYTHON), str(ROOT / "bench" / "highway_side.py"),
                        str(Path(tmp) / "job.json"), str(Path(tmp) / "out.json")], check=True)
        theirs = json.loads((Path(tmp) / "out.json").read_text())
    ours = run_job(spec, make=lambda env_id, config: make_env(env_id, config))
    result = {"env_id": args.env, "seeds": args.seeds, **compare(theirs, ours)}
    OUT.mkdir(exist_ok=True)
    (OUT / "highway-1.8.2.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"{args.env}, highway-env {result['versions']['theirs']} (stock) against "
          f"{result['versions']['ours']}'s accelerated simulator, seeds {args.seeds}: "
          + ("identical" if result["identical"] else "they differ"))
    for name, r in result["episodes"].items():
        d = r["first_difference"]
        where = "identical" if d is None else f"first differ at step {d['step']} in {d['field']}"
        print(f"  {name}: {where}; return {r['return_theirs']:.2f} ({r['steps_theirs']} steps) "
              f"against {r['return_ours']:.2f} ({r['steps_ours']} steps)")
    for policy, means in result["mean_return"].items():
        print(f"  {policy} policy, mean return: {means['theirs']:.2f} (1.8.2) against "
              f"{means['ours']:.2f} (ours)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
