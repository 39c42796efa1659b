"""`make bench`: env steps/s and updates/s of the serial trainer vs the zenoh cluster with 1 and
2 actors (and 2 actors with the learner not pinned to its own CPU), at updates_per_step 1, measured one after the other on this machine in one run.

All of them run the same config (default: bagsac, moderate, highway-fast-v0, 2,000 steps, no
evaluation so that only training is timed). Throughput counts from the first transition to
the last update (serial: the whole loop). Prints a table and the ratios to serial, and writes
them to bench-results/throughput.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from common.config import preset
from services.serial.trainer import SerialTrainer

OUT = Path("bench-results")


def bench_config(args: argparse.Namespace, run_id: str):
    cfg = preset(args.method, level=args.level, env_id=args.env, seed=0, total_steps=args.steps)
    cfg.run_id = run_id
    cfg.runs_dir = str(OUT / "runs")
    cfg.train.eval_episodes = 0
    cfg.cluster.eval_actor = False
    return cfg.validate()


def run_serial(args: argparse.Namespace) -> dict:
    summary = SerialTrainer(bench_config(args, "bench-serial"), quiet=True).run()
    return {"env_steps_per_s": summary["env_steps_per_s"], "updates_per_s": summary["updates_per_s"],
            "env_steps": summary["env_steps"], "updates": summary["updates"]}


def run_cluster(args: argparse.Namespace, actors: int, port: int, pinned: bool = True) -> dict:
    run_id = f"bench-cluster-{actors}" + ("" if pinned else "-unpinned")
    cfg = bench_config(args, run_id)
    argv = [sys.executable, "-m", "services.cluster", "up", "--method", args.method,
            "--level", args.level, "--env", args.env, "--steps", str(args.steps), "--seed", "0",
            "--run-id", run_id, "--runs-dir", cfg.runs_dir, "--actors", str(actors),
            "--port", str(port), "--refresh", "5", "--set", "train.eval_episodes=0",
            "--set", "cluster.eval_actor=false", "--set", f"cluster.pin_learner={pinned}"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=3600)
    if proc.returncode != 0:
        raise SystemExit(f"cluster with {actors} actor(s) failed:\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}")
    summary = json.loads((Path(cfg.runs_dir) / run_id / "summary.json").read_text())
    return {k: summary[k] for k in ("env_steps_per_s", "updates_per_s", "env_steps", "updates",
                                     "policy_lag")}


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.throughput", description=__doc__)
    parser.add_argument("--method", default="bagsac")
    parser.add_argument("--level", default="moderate")
    parser.add_argument("--env", default="highway-fast-v0")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--port", type=int, default=7547)
    args = parser.parse_args()
    OUT.mkdir(exist_ok=True)
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}"
    print(f"bench: {args.method} / {args.level} / {args.env}, {args.steps} env steps each; {machine}",
          flush=True)
    rows = {}
    t0 = time.time()
    rows["serial"] = run_serial(args)
    print(f"  serial     {rows['serial']['env_steps_per_s']:7.1f} env/s", flush=True)
    for name, actors, pinned in (("cluster-1", 1, True), ("cluster-2", 2, True),
                                 ("cluster-2-unpinned", 2, False)):
        rows[name] = run_cluster(args, actors, args.port + len(rows), pinned)
        print(f"  {name:18s} {rows[name]['env_steps_per_s']:7.1f} env/s", flush=True)
    base = rows["serial"]["env_steps_per_s"]
    print(f"\n| mode | env steps/s | updates/s | updates per env step | x serial env steps/s |")
    print("|---|---|---|---|---|")
    for name, r in rows.items():
        r["ratio_vs_serial"] = r["env_steps_per_s"] / base
        print(f"| {name} | {r['env_steps_per_s']:.1f} | {r['updates_per_s']:.1f} | "
              f"{r['updates'] / r['env_steps']:.3f} | {r['ratio_vs_serial']:.2f} |")
    result = {"config": vars(args), "machine": machine, "seconds": time.time() - t0, "rows": rows}
    (OUT / "throughput.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"\nwritten to {OUT / 'throughput.json'}")


if __name__ == "__main__":
    main()
