"""A run directory belongs to one live launcher, and a clean stop is not a failure: a second
`up` on a live run changes nothing and names the owner; `down` leaves status stopped with the
counts reached and the last checkpoint, and the run resumes to its end with every eval once."""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from common.run import checkpoint, rundir
from common.telemetry.metrics import read_metrics
from tests.conftest import ON_THE_BUS
from tests.test_cluster_faults import Launch

pytestmark = ON_THE_BUS

PORT = 18500 + os.getpid() % 300
SETS = ("train.checkpoint_every=400", "train.eval_every=300", "train.eval_episodes=1")
STEPS = 3000  # long enough that `down` comes well before the end


def fingerprint(run_dir: Path) -> dict[str, str]:
    """A hash of every file a launch writes once at its start (secrets, ACL, config, pids)."""
    names = ["config.json", "pids.json", "access-control.json", "secrets/router-users.txt"]
    names += sorted(str(p.relative_to(run_dir)) for p in (run_dir / "secrets").iterdir())
    return {n: hashlib.sha256((run_dir / n).read_bytes()).hexdigest() for n in names
            if (run_dir / n).exists()}


@pytest.mark.slow
def test_a_second_launch_on_a_live_run_changes_nothing_and_down_stops_it_resumable(tmp_path):
    run = Launch(tmp_path, "owned", PORT, STEPS, *SETS)
    run.wait_for_step(500)
    before = fingerprint(run.run_dir)
    current = (tmp_path / ".current").read_text()
    metrics_size = (run.run_dir / "metrics.jsonl").stat().st_size
    rrds = sorted(p.name for p in run.run_dir.glob("*.rrd"))
    assert "pids.json" in before and rrds

    second = subprocess.run(
        [sys.executable, "-m", "services.launcher", "up", "--method", "bagsac", "--steps", "3000",
         "--run-id", "owned", "--runs-dir", str(tmp_path), "--port", str(PORT)],
        capture_output=True, text=True, timeout=120)
    assert second.returncode == 2
    assert second.stderr.strip().splitlines() == [
        f"config error: run_id: run owned is live: launcher pid {run.proc.pid} owns "
        f"{run.run_dir}; nothing was changed (make down stops it)"]
    assert fingerprint(run.run_dir) == before
    assert (tmp_path / ".current").read_text() == current
    assert (run.run_dir / "metrics.jsonl").stat().st_size >= metrics_size
    assert sorted(p.name for p in run.run_dir.glob("*.rrd")) == rrds

    run.wait_for_step(700)  # past the checkpoint at 400
    down = subprocess.run([sys.executable, "-m", "services.launcher", "down", "--runs-dir",
                           str(tmp_path), "--port", str(PORT)], capture_output=True, text=True,
                          timeout=120)
    assert down.returncode == 0 and "owned" in down.stdout, down.stdout + down.stderr
    code, summary, out = run.finish()
    assert code == 0, out[-2000:]
    assert summary["status"] == "stopped" and "make down" in summary["reason"]
    assert summary["env_steps"] >= 700 and summary["updates"] > 0
    saved_at = sum(checkpoint.load(run.run_dir / "checkpoints" / "learner-0.pt")["inserted"].values())
    assert summary["last_checkpoint"] == saved_at and 400 <= saved_at <= summary["env_steps"]
    assert "stopped (stop from cluster: make down)" in out and "make up RESUME=owned" in out

    resume = subprocess.run(
        [sys.executable, "-m", "services.launcher", "up", "--config", str(run.run_dir / "config.json"),
         "--resume", "--runs-dir", str(tmp_path), "--port", str(PORT), "--refresh", "1"],
        capture_output=True, text=True, timeout=400)
    assert resume.returncode == 0, resume.stdout[-3000:]
    summary = json.loads((run.run_dir / "summary.json").read_text())
    assert summary["status"] == "done" and summary["env_steps"] == STEPS
    evals = [e["env_step"] for e in read_metrics(run.run_dir / "metrics.jsonl", "eval")]
    assert evals == list(range(300, STEPS + 1, 300))  # every eval once: none lost, none twice


def test_a_live_learner_keeps_the_run_even_when_its_launcher_is_gone(tmp_path):
    held = rundir.hold_writer_lock(tmp_path / "r", "learner")
    try:
        with pytest.raises(rundir.ConfigError, match=rf"^run_id: run r is live: learner pid {os.getpid()} writes"):
            rundir.own(tmp_path / "r", "launcher")
    finally:
        held.close()
    rundir.own(tmp_path / "r", "launcher").close()  # free once the learner is gone


def test_a_run_has_one_owner_at_a_time(tmp_path):
    first = rundir.own(tmp_path / "r", "launcher")
    with pytest.raises(rundir.ConfigError, match=rf"^run_id: run r is live: launcher pid {os.getpid()} owns"):
        rundir.own(tmp_path / "r", "serial")
    first.close()
    rundir.own(tmp_path / "r", "serial").close()


def test_a_stopped_run_is_reported_as_resumable_not_failed(tmp_path, capsys):
    from types import SimpleNamespace

    from common.config import preset
    from common.run.summary import RunSummary
    from services.launcher.__main__ import _report

    cfg = preset("bagsac")
    cfg.run_id = "r"
    RunSummary(run_id="r", method="bagsac", status="stopped", reason="stop from cluster: make down",
               env_steps=700, updates=500, last_checkpoint=400).write(tmp_path)
    children = SimpleNamespace(children={}, history=[])
    code = _report(tmp_path, cfg, children, SimpleNamespace(report=lambda: None), None, None)
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "stopped" and summary["last_checkpoint"] == 400
    assert "run r stopped (stop from cluster: make down) at env step 700, 500 updates; resume " \
           "from env step 400 with make up RESUME=r" in capsys.readouterr().out
