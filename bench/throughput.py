"""Training throughput of one config: the serial trainer, and the zenoh cluster with a given
number of actors, with each process's CPU share.

Every mode runs the same config with no evaluation, so that only training is timed.
Throughput counts from the first transition to the last update (serial: the whole loop).
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from common.config import preset
from services.serial.trainer import SerialTrainer

OUT = Path("bench-results")


@dataclass(frozen=True)
class Setting:
    """What every mode of one throughput comparison runs."""

    method: str
    level: str
    env: str
    steps: int
    update: str  # sac.update


def bench_config(setting: Setting, run_id: str):
    cfg = preset(setting.method, level=setting.level, env_id=setting.env, seed=0,
                 total_steps=setting.steps)
    cfg.sac.update = setting.update
    cfg.run_id = run_id
    cfg.runs_dir = str(OUT / "runs")
    cfg.train.eval_episodes = 0
    cfg.cluster.eval_actor = False
    return cfg.validate()


def run_serial(setting: Setting, repeat: int = 0) -> dict:
    """The serial trainer's training throughput (`repeat`: which of several runs, in its id)."""
    run_id = f"bench-serial-{setting.env}" + (f"-{repeat}" if repeat else "")
    summary = SerialTrainer(bench_config(setting, run_id), quiet=True).run()
    return {"env_steps_per_s": summary["env_steps_per_s"], "updates_per_s": summary["updates_per_s"],
            "env_steps": summary["env_steps"], "updates": summary["updates"]}


def run_cluster(setting: Setting, actors: int, port: int) -> dict:
    """A local cluster run's throughput and the CPU share of each of its processes."""
    run_id = f"bench-cluster-{actors}-{setting.env}"
    cfg = bench_config(setting, run_id)
    argv = [sys.executable, "-m", "services.launcher", "up", "--method", setting.method,
            "--level", setting.level, "--env", setting.env, "--steps", str(setting.steps),
            "--seed", "0", "--run-id", run_id, "--runs-dir", cfg.runs_dir, "--actors", str(actors),
            "--port", str(port), "--refresh", "5", "--set", "train.eval_episodes=0",
            "--set", f"sac.update={setting.update}",
            "--set", "cluster.eval_actor=false"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise SystemExit(f"cluster with {actors} actor(s) failed:\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}")
    summary = json.loads((Path(cfg.runs_dir) / run_id / "summary.json").read_text())
    return {k: summary[k] for k in ("env_steps_per_s", "updates_per_s", "env_steps", "updates",
                                     "policy_lag", "learner_idle_fraction", "learner_waits_s",
                                     "learner_cpu_ms_per_update", "cpu", "placement")}
