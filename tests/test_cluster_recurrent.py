"""GRU-SAC on a real cluster: two actors of two envs each feed four streams of the learner's
sequence replay, and the run ends with its evaluations."""

import json
import os
import subprocess
import sys

import pytest

from common.telemetry.metrics import read_metrics
from tests.conftest import ON_THE_BUS

pytestmark = [pytest.mark.slow, ON_THE_BUS]
PORT = 17990 + os.getpid() % 9
STEPS = 600


def test_gru_sac_trains_in_a_cluster_with_a_stream_per_env(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "services.launcher", "up", "--method", "gru-sac", "--steps",
         str(STEPS), "--run-id", "it-gru", "--runs-dir", str(tmp_path), "--port", str(PORT),
         "--refresh", "5", "--set", "cluster.envs_per_actor=2", "--set", "train.eval_every=300",
         "--set", "train.eval_episodes=2", "--set", "sac.hidden_size=32",
         "--set", "recurrent.gru_size=32", "--set", 'env.highway_config={"duration": 4}'],
        capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    run = tmp_path / "it-gru"
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "done" and summary["updates"] == STEPS - 256 + 1
    streams = summary["replay_streams"]  # actor-0's envs 0, 1, then actor-1's
    assert len(streams) == 4 and min(streams) > 0 and sum(streams) == STEPS
    evals = list(read_metrics(run / "metrics.jsonl", "eval"))
    assert [e["env_step"] for e in evals] == [300, 600]
    steps = list(read_metrics(run / "metrics.jsonl", "step"))
    assert steps and all(r["lambda"] == 0.0 and "distill_loss" not in r for r in steps)
