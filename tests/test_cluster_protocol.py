"""Cluster runs checked for what the paper's protocol needs: evaluations labelled with the
weights they scored however slow the eval actor is, a bounded lambda staleness, and seeds
that reproduce initial weights (serial = cluster) and each actor's first transitions."""

import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from common.bus.keys import Keys
from common.bus.session import client_config
from common.config import preset
from common.security.access import LAUNCHER
from common.telemetry.metrics import read_metrics
from services.launcher import security
from services.launcher.__main__ import router_command, service_commands, stop_processes
from services.serial.trainer import SerialTrainer
from tests.conftest import ON_THE_BUS, cluster_up_argv

pytestmark = [pytest.mark.slow, ON_THE_BUS]

PORT = 17950 + os.getpid() % 40
# The eval actor, slowed by 3 s per evaluation: far slower than the 150 training steps between
# evaluations, so snapshots queue up and the last ones are scored after training ends.
SLOW_EVAL_ACTOR = ("import sys, time; import services.actor.service as s; real = s.evaluate; "
                   "s.evaluate = lambda *a, **k: (time.sleep(3.0), real(*a, **k))[1]; "
                   "s.ActorService().run()")


def protocol_config(runs: Path, run_id: str, steps: int, **sets):
    cfg = preset("bagsac", level="moderate", env_id="highway-fast-v0", seed=11, total_steps=steps)
    cfg.run_id, cfg.runs_dir = run_id, str(runs)
    cfg.sac.learning_starts = cfg.sac.batch_size = cfg.ensemble.batch_size = 64
    cfg.sac.hidden_size = 32
    cfg.guidance.warmup_steps = 100
    cfg.env.highway_config = {"duration": 8}
    cfg.train.eval_every, cfg.train.eval_episodes = 150, 1
    for dotted, value in sets.items():
        section, name = dotted.split("__")
        setattr(getattr(cfg, section), name, value)
    return cfg.validate()


def open_client(port: int, run_dir: Path, name: str, timeout: float = 60.0) -> zenoh.Session:
    """A session as `name` with the run's credentials, once the launcher has written them."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            settings = security.saved(run_dir, name)
            if settings is not None:
                return zenoh.open(client_config([f"tcp/127.0.0.1:{port}"], settings))
        except zenoh.ZError:
            pass
        if time.monotonic() > deadline:
            raise TimeoutError(f"no router at port {port} admitting {name}")
        time.sleep(0.2)


def test_a_slow_eval_actor_scores_exactly_the_weights_of_each_eval_step(tmp_path):
    cfg = protocol_config(tmp_path, "slow-eval", 900, cluster__max_lambda_lag=0)
    run_dir = tmp_path / cfg.run_id
    (run_dir / "logs").mkdir(parents=True)
    config_path = run_dir / "config.json"
    config_path.write_text(json.dumps(cfg.to_dict()))
    endpoint = f"tcp/127.0.0.1:{PORT}"
    bus = security.prepare(run_dir, cfg)
    commands = service_commands(cfg, config_path, endpoint, None, bus=bus)
    commands["actor-eval"] = [sys.executable, "-c", SLOW_EVAL_ACTOR] + commands["actor-eval"][3:]
    procs = {"router": subprocess.Popen(router_command(endpoint, bus))}
    session = open_client(PORT, run_dir, LAUNCHER)
    try:
        for name, argv in commands.items():
            log = (run_dir / "logs" / f"{name}.log").open("w")
            procs[name] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
        procs["learner-0"].wait(timeout=400)
    finally:
        stop_processes(session, cfg, procs, "test over")
        session.close()
    assert procs["learner-0"].returncode == 0, (run_dir / "logs" / "learner-0.log").read_text()[-2000:]

    evals = list(read_metrics(run_dir / "metrics.jsonl", "eval"))
    labels = [e["env_step"] for e in evals]
    assert labels == [150, 300, 450, 600, 750, 900]  # every evaluation, in order, once
    # the weights the learner had at env step k: exactly k - learning_starts + 1 updates
    assert [e["policy_version"] for e in evals] == [k - 64 + 1 for k in labels]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["eval_seconds"] >= 6 * 3.0  # the slowed evaluations, reported
    assert summary["env_steps"] == 900 and summary["updates"] == 900 - 64 + 1
    # max_lambda_lag 0: no update used a lambda older than the learner's own step count
    assert summary["lambda_lag"]["max"] == 0


def launch(runs: Path, run_id: str, port: int, steps: int) -> tuple[subprocess.CompletedProcess, dict]:
    """A cluster run via `services.launcher up`, recording each actor's first transition batch."""
    # Updates wait for 256 transitions, more than one actor's share of the run (1.5 x 300 / 2),
    # so each actor's first batch is acted by the initial weights however late it starts: with
    # updates from 64 transitions, a late actor-1 could adopt newer weights before its first step.
    argv = cluster_up_argv(runs, run_id, port, steps, seed=11, refresh=1) + [
        "--set", "sac.learning_starts=256"]
    launcher = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    first: dict[str, bytes] = {}

    def on_sample(sample: zenoh.Sample) -> None:
        message = msgpack.unpackb(sample.payload.to_bytes())
        if message["seq"] == 0:
            first[str(sample.key_expr).rsplit("/", 1)[-1]] = message
    session = open_client(port, runs / run_id, "learner-0")  # the learner may read transitions
    subscriber = session.declare_subscriber(Keys(run_id).all_transitions, on_sample)
    out, _ = launcher.communicate(timeout=400)
    subscriber.undeclare()
    session.close()
    return subprocess.CompletedProcess(argv, launcher.returncode, out), first


def test_seeds_reproduce_initial_weights_and_first_transitions(tmp_path):
    runs = tmp_path / "runs"
    with ThreadPoolExecutor(2) as pool:  # two clusters at once, each on its own router
        (one, first_a), (two, first_b) = pool.map(
            lambda args: launch(runs, *args, 300), [("seeded-a", PORT + 50), ("seeded-b", PORT + 51)])
    assert one.returncode == 0 and two.returncode == 0, one.stdout[-2000:] + two.stdout[-2000:]
    assert set(first_a) == set(first_b) == {"actor-0", "actor-1"}
    for actor in first_a:
        arrays_a, arrays_b = first_a[actor]["arrays"], first_b[actor]["arrays"]
        assert not np.frombuffer(arrays_a["policy_version"]["data"], "<i8").any(), actor
        for name in arrays_a:
            assert arrays_a[name]["data"] == arrays_b[name]["data"], (actor, name)
    # the two actors play different scenarios
    assert first_a["actor-0"]["arrays"]["state"]["data"] != first_a["actor-1"]["arrays"]["state"]["data"]

    serial_cfg = protocol_config(runs, "seeded-serial", 20)
    serial_cfg.train.eval_episodes = 0
    serial = SerialTrainer(serial_cfg, quiet=True).run()
    summaries = [json.loads((runs / r / "summary.json").read_text()) for r in ("seeded-a", "seeded-b")]
    assert summaries[0]["initial_weights"] == summaries[1]["initial_weights"] == serial["initial_weights"]
    other_seed = protocol_config(runs, "seeded-other", 20)
    other_seed.train.seed, other_seed.train.eval_episodes = 12, 0
    assert SerialTrainer(other_seed, quiet=True).run()["initial_weights"] != serial["initial_weights"]

