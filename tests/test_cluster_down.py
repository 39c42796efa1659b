"""`down` in the middle of a run: a clean stop over zenoh, complete .rrd files, no process left."""

import json
import os
import subprocess
import sys
import time

import pytest

from services.launcher.__main__ import pid_alive
from tests.conftest import ON_THE_BUS, read_rrd_scalars

pytestmark = [pytest.mark.slow, ON_THE_BUS]
PORT = 17950 + os.getpid() % 40


def test_down_mid_run_stops_everything_cleanly(tmp_path):
    up = subprocess.Popen(
        [sys.executable, "-m", "services.launcher", "up", "--method", "gsac", "--steps", "100000",
         "--run-id", "it-down", "--runs-dir", str(tmp_path), "--port", str(PORT), "--refresh", "1",
         "--set", "train.eval_episodes=0", "--set", "cluster.eval_actor=false"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    metrics = tmp_path / "it-down" / "metrics.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (metrics.exists() and metrics.stat().st_size > 0):
        time.sleep(0.5)  # the learner writes step records once it updates
    assert metrics.exists(), "the cluster never started updating"
    down = subprocess.run([sys.executable, "-m", "services.launcher", "down", "--runs-dir",
                           str(tmp_path), "--port", str(PORT)], capture_output=True, text=True,
                          timeout=120)
    assert down.returncode == 0, down.stdout + down.stderr
    out, _ = up.communicate(timeout=60)
    assert up.returncode == 0, out[-2000:]  # a clean stop is not a failure
    summary = json.loads((tmp_path / "it-down" / "summary.json").read_text())
    assert summary["status"] == "stopped" and summary["env_steps"] > 0
    pids = json.loads((tmp_path / "it-down" / "pids.json").read_text())
    assert not [name for name, pid in pids.items() if pid_alive(pid)]
    for name in ("learner-0", "ensemble-0", "actor-0", "actor-1"):
        log = (tmp_path / "it-down" / "logs" / f"{name}.log").read_text()
        assert "stopped (stop from cluster: make down)" in log, log[-500:]
    lam = read_rrd_scalars(tmp_path / "it-down" / "ensemble-0.rrd")["/guidance/lambda"][1]
    assert len(lam) > 0 and set(lam) == {0.1}  # gsac: fixed lambda, still logged by the ensemble
    again = subprocess.run([sys.executable, "-m", "services.launcher", "down", "--runs-dir",
                            str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert "nothing running" in again.stdout
