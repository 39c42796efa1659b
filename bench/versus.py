"""`python -m bench.versus COMMIT`: this checkout's simulator and ensemble step against another
commit's, side by side in one run: the other commit is checked out in a temporary git
worktree, and each measurement alternates between the two trees, each in a fresh process.

- sim: a severe PomdpEnv under seeded uniform random actions (bench/sim.py's loop, resets
  included), env steps/s: the other commit's accelerated env, and this checkout's numpy and
  compiled ones, `--rounds` rounds;
- ensemble: bench/ensemble.py's `measure` (CPU ms per transition and its bound) run on each
  tree, `--rounds` rounds.

Writes bench-results/versus-<commit>.json. Run nothing else meanwhile.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.throughput import OUT

ROOT = Path(__file__).resolve().parent.parent
ENVS = ("highway-v0", "highway-fast-v0")

SIM_LOOP = r'''
import json, sys, time, numpy as np
from common.config import preset
from common.env.pomdp import PomdpEnv
env_id, steps, compiled = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1"
cfg = preset("bagsac", level="severe", env_id=env_id, seed=0)
cfg.env.accelerated = True
if hasattr(cfg.env, "compiled"):  # a commit before the compiled core has no such field
    cfg.env.compiled = compiled
env = PomdpEnv(cfg.validate().env, cfg.pomdp, 0)
rng = np.random.default_rng(0)
start = time.perf_counter()
env.reset()
for _ in range(steps):
    out = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
    if out.terminated or out.truncated:
        env.reset()
print(json.dumps({"steps_per_s": steps / (time.perf_counter() - start)}))
'''

# bench/ensemble.py of this checkout, run against either tree's `common`
ENSEMBLE = r'''
import importlib.util, json, sys
spec = importlib.util.spec_from_file_location("ensemble_bench", sys.argv[1])
module = importlib.util.module_from_spec(spec)
spec.loader.exec_module(module)
print(json.dumps(module.measure()))
'''


def run_in(tree: Path, code: str, *args: str) -> dict:
    """Run `code` with `tree` first on the import path, in a fresh process; its JSON line."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                         cwd=tempfile.gettempdir(), env=env)
    lines = [line for line in out.stdout.splitlines() if line.startswith("{")]
    if out.returncode or not lines:
        raise RuntimeError(f"{tree}: {(out.stderr.strip().splitlines() or ['no output'])[-1]}")
    return json.loads(lines[-1])


def measure(other: Path, rounds: int, sim_steps: int, slow_steps: int) -> dict:
    sim: dict[str, dict[str, list[float]]] = {}
    for env_id in ENVS:
        rows = sim[env_id] = {"other-accelerated": [], "this-numpy": [], "this-compiled": []}
        for _ in range(rounds):
            for label, tree, compiled, steps in (("other-accelerated", other, "0", slow_steps),
                                                 ("this-compiled", ROOT, "1", sim_steps),
                                                 ("this-numpy", ROOT, "0", slow_steps)):
                rows[label].append(run_in(tree, SIM_LOOP, env_id, str(steps), compiled)["steps_per_s"])
        best = {label: max(v) for label, v in rows.items()}
        print(f"  sim {env_id}: other commit's accelerated {best['other-accelerated']:.1f}, this "
              f"numpy {best['this-numpy']:.1f}, compiled {best['this-compiled']:.1f} env steps/s "
              f"(x{best['this-compiled'] / best['other-accelerated']:.1f} the other's, "
              f"x{best['this-compiled'] / best['this-numpy']:.1f} numpy)", flush=True)
    ensemble: dict[str, list[dict]] = {"other": [], "this": []}
    script = str(ROOT / "bench" / "ensemble.py")
    for _ in range(rounds):
        for label, tree in (("this", ROOT), ("other", other)):
            ensemble[label].append(run_in(tree, ENSEMBLE, script))
    ms = {label: statistics.median(r["cpu_ms_per_transition"] for r in v)
          for label, v in ensemble.items()}
    bound = statistics.median(r["compute_bound_ms"] for r in ensemble["this"])
    print(f"  ensemble: {ms['this']:.3f} ms per transition here, {ms['other']:.3f} at the other "
          f"commit (x{ms['other'] / ms['this']:.2f}); its compute bound {bound:.3f} ms", flush=True)
    return {"sim": sim, "ensemble": ensemble}


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.versus", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("commit", help="the commit to hold this checkout against")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--sim-steps", type=int, default=3000, help="env steps of a compiled round")
    parser.add_argument("--slow-steps", type=int, default=600,
                        help="env steps of a numpy round (the other commit's and this one's)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        other = Path(scratch) / "other"
        added = subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach",
                                str(other), args.commit], capture_output=True, text=True)
        if added.returncode:
            why = (added.stderr.strip().splitlines() or ["git worktree add failed"])[-1]
            sys.exit(f"bench.versus: cannot check out {args.commit!r}: {why}")
        try:
            result = measure(other, args.rounds, args.sim_steps, args.slow_steps)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(other)],
                           capture_output=True)
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()
    result.update({"this": head, "other": args.commit, "rounds": args.rounds})
    OUT.mkdir(exist_ok=True)
    path = OUT / f"versus-{args.commit}.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written to {path}")


if __name__ == "__main__":
    main()
