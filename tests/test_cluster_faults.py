"""The cluster survives its faults and fails loudly when it cannot: real processes killed and
frozen as a user's machine would, on loopback."""

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from common.bus.keys import Keys
from common.bus.session import open_session
from common.bus.wire import WireError, decode, encode
from common.config import preset
from common.run import checkpoint
from services.context import run_schemas
from services.launcher.__main__ import pid_alive
from tests.conftest import ON_THE_BUS, cluster_up_argv

pytestmark = [pytest.mark.slow, ON_THE_BUS]

PORT = 18100 + os.getpid() % 300


class Launch:
    """`services.launcher up` in the background, its output collected line by line."""

    def __init__(self, runs: Path, run_id: str, port: int, steps: int, *sets: str):
        self.run_dir, self.port, self.lines = runs / run_id, port, []
        argv = cluster_up_argv(runs, run_id, port, steps, seed=5, refresh=0.5)
        for item in sets:
            argv += ["--set", item]
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.reader = threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True)
        self.reader.start()

    def env_step(self) -> int:
        steps = [int(m.group(1)) for line in list(self.lines) for m in [re.search(r"env (\d+)/", line)] if m]
        return max(steps, default=0)

    def wait_for_step(self, step: int, timeout: float = 240) -> None:
        deadline = time.monotonic() + timeout
        while self.env_step() < step:
            assert self.proc.poll() is None, "".join(self.lines)[-3000:]
            assert time.monotonic() < deadline, f"no env step {step}: " + "".join(self.lines)[-3000:]
            time.sleep(0.2)

    def pids(self) -> dict[str, int]:
        return json.loads((self.run_dir / "pids.json").read_text())

    def finish(self, timeout: float = 400) -> tuple[int, dict, str]:
        code = self.proc.wait(timeout=timeout)
        self.reader.join(timeout=10)
        return code, json.loads((self.run_dir / "summary.json").read_text()), "".join(self.lines)


def test_killed_actor_ensemble_and_router_are_restarted_and_the_run_completes(tmp_path):
    run = Launch(tmp_path, "survives", PORT, 1500)
    run.wait_for_step(300)
    os.kill(run.pids()["actor-1"], signal.SIGKILL)
    run.wait_for_step(700)
    os.kill(run.pids()["ensemble-0"], signal.SIGKILL)
    run.wait_for_step(1000)
    os.kill(run.pids()["router"], signal.SIGKILL)  # every session reconnects to the new one
    code, summary, out = run.finish()
    assert code == 0, out[-3000:]
    assert summary["status"] == "done"
    assert summary["env_steps"] == 1500 and summary["updates"] == 1500 - 64 + 1
    assert sorted(r["process"] for r in summary["restarts"]) == ["actor-1", "ensemble-0", "router"]
    assert all(r["exit_code"] == -signal.SIGKILL for r in summary["restarts"])
    assert "ensemble-0 exited with code -9; restarting" in out
    # the restarted processes wrote new recordings beside the first ones
    assert (run.run_dir / "actor-1.1.rrd").exists() and (run.run_dir / "ensemble-0.1.rrd").exists()
    assert "joining the run at env step" in (run.run_dir / "logs" / "ensemble-0.log").read_text()


def test_a_frozen_ensemble_fails_the_run_with_the_reason(tmp_path):
    run = Launch(tmp_path, "frozen", PORT + 1, 3000, "cluster.lambda_timeout_s=4")
    run.wait_for_step(200)
    ensemble = run.pids()["ensemble-0"]
    os.kill(ensemble, signal.SIGSTOP)  # alive (not restarted) but silent
    try:
        code, summary, out = run.finish()
    finally:
        if pid_alive(ensemble):
            os.kill(ensemble, signal.SIGKILL)
    assert code == 1
    assert summary["status"] == "failed"
    assert "no lambda from the ensemble" in summary["reason"]
    assert "FAILED: no lambda from the ensemble" in out
    assert summary["env_steps"] < 3000
    # the launcher continued the stopped process, which then stopped cleanly on its own
    log = (run.run_dir / "logs" / "ensemble-0.log").read_text()
    assert "[ensemble-0] stopped (stop from " in log


def test_sigterm_to_the_launcher_stops_every_child_and_frees_the_port(tmp_path):
    run = Launch(tmp_path, "sigterm", PORT + 2, 5000)
    run.wait_for_step(100)
    pids = run.pids()
    run.proc.send_signal(signal.SIGTERM)
    code, summary, out = run.finish(timeout=60)
    assert code == 0 and summary["status"] == "stopped"  # a clean stop, resumable
    assert "SIGTERM" in summary["reason"]
    assert not [name for name, pid in pids.items() if pid_alive(pid)]
    with socket.socket() as s:  # nothing listens on the router's port any more
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as servers do: TIME_WAIT is fine
        s.bind(("127.0.0.1", PORT + 2))
        s.listen()


def test_a_killed_learner_is_resumed_from_its_checkpoint_with_the_right_counts(tmp_path):
    sets = ("train.checkpoint_every=400", "train.eval_every=300", "train.eval_episodes=1")
    run = Launch(tmp_path, "resumed", PORT + 3, 1200, *sets)
    run.wait_for_step(650)
    os.kill(run.pids()["learner-0"], signal.SIGKILL)
    code, summary, out = run.finish()
    assert code == 1 and summary["status"] == "failed"
    assert "learner exited with code -9" in summary["reason"]
    assert (run.run_dir / "checkpoints" / "learner-0.pt").exists()
    assert (run.run_dir / "checkpoints" / "ensemble-0.pt").exists()
    # the kill lands at env step 650 or a little later (the launcher's progress lines are 0.5 s
    # apart), so the learner's newest checkpoint is the one at 400 or, on a fast run, at 800
    saved_at = sum(checkpoint.load(run.run_dir / "checkpoints" / "learner-0.pt")["inserted"].values())
    assert saved_at in (400, 800)

    resume = subprocess.run(
        [sys.executable, "-m", "services.launcher", "up", "--config", str(run.run_dir / "config.json"),
         "--resume", "--runs-dir", str(tmp_path), "--port", str(PORT + 3), "--refresh", "1"],
        capture_output=True, text=True, timeout=400)
    assert resume.returncode == 0, resume.stdout[-3000:]
    summary = json.loads((run.run_dir / "summary.json").read_text())
    assert summary["status"] == "done"
    assert summary["env_steps"] == 1200 and summary["updates"] == 1200 - 64 + 1
    assert f"resumed at env step {saved_at}" in (run.run_dir / "logs" / "learner-0.log").read_text()
    from common.telemetry.metrics import read_metrics
    evals = [e["env_step"] for e in read_metrics(run.run_dir / "metrics.jsonl", "eval")]
    assert evals == [300, 600, 900, 1200]  # none lost, none twice: cut back to the checkpoint
    assert [e["policy_version"] for e in read_metrics(run.run_dir / "metrics.jsonl", "eval")] == \
        [k - 64 + 1 for k in evals]


def test_an_ensemble_sends_its_newest_lambda_and_models_again_in_a_quiet_run(tmp_path):
    """A learner that missed the ensemble's lambda_t and models (a router restart drops what is
    in flight) holds its actors back, so nothing would make the ensemble send again: it must
    send them again by itself. Here the learner's part is played by the test, which listens only
    from after the ensemble's join, where it sent both."""
    port, run_dir = PORT + 4, tmp_path / "quiet"
    cfg = preset("bagsac-row", "moderate", total_steps=2000)
    cfg.run_id, cfg.runs_dir, cfg.cluster.secure = "quiet", str(tmp_path), False
    cfg.validate()
    run_dir.mkdir()
    (run_dir / "config.json").write_text(json.dumps(cfg.to_dict()))
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen([sys.executable, "-m", "services.router", "--listen", endpoint],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = (tmp_path / "ensemble.log").open("w")
    ensemble = subprocess.Popen([sys.executable, "-m", "services.ensemble", "--config",
                                 str(run_dir / "config.json"), "--connect", endpoint],
                                stdout=log, stderr=subprocess.STDOUT)
    keys, schemas = Keys("quiet"), run_schemas(cfg)
    session = open_session([endpoint], timeout_s=60)
    try:
        progress = session.declare_publisher(keys.progress)
        joined = "joining the run at env step 600"
        deadline = time.monotonic() + 120
        while joined not in (tmp_path / "ensemble.log").read_text():
            assert ensemble.poll() is None and time.monotonic() < deadline, \
                (tmp_path / "ensemble.log").read_text()
            progress.put(encode(schemas.progress, {
                "sender": "learner-0", "env_step": 600, "updates": 537, "policy_version": 537,
                "lambda": 0.5, "updates_per_s": 0.0, "env_steps_per_s": 0.0, "done": False,
                "inserted": {"actor-0": 300, "actor-1": 300}, "starved_s": 0.0, "held_s": 0.0}, {}))
            time.sleep(0.25)
        heard: dict[str, list[int]] = {"lambda": [], "models": []}

        def listen(name, schema):
            def on_sample(sample):
                try:
                    heard[name].append(decode(sample.payload.to_bytes(), schema).scalars["env_step"])
                except WireError as exc:
                    heard[name].append(str(exc))
            return on_sample
        subs = [session.declare_subscriber(keys.lam, listen("lambda", schemas.lam)),
                session.declare_subscriber(keys.ensemble_weights,
                                           listen("models", schemas.ensemble_weights))]
        time.sleep(3 * 2.0)  # RESEND_EVERY_S, three times over
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
        for proc in (ensemble, router):
            proc.terminate()
            proc.wait(timeout=30)
        log.close()
    assert heard["lambda"] and set(heard["lambda"]) == {600}, heard
    assert heard["models"] and set(heard["models"]) == {600}, heard
