"""What a service's own credentials can and cannot do on its own keys: valid-looking batches that
replay rows, restart too low or jump ahead, a policy version never published, a payload over
the cap, and a lambda_t from the future are refused by every receiver, counted, and leave the
lambda_t staleness bound working (docs/security.md, threat model)."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common.bus import wire
from common.bus.intake import Intake, rows_in_flight, version_slack
from common.bus.keys import Keys
from common.bus.session import open_session
from common.config import from_dict, preset
from common.security.access import LAUNCHER
from services.launcher import security
from services.learner.service import lambda_ahead, lambda_too_old
from services.schemas import schemas_without_weights
from tests.conftest import ON_THE_BUS, drops_of_receivers, settled

pytestmark = ON_THE_BUS

PORT = 18900 + os.getpid() % 90


@pytest.fixture
def cfg():
    return preset("bagsac", "moderate", total_steps=4000).validate()


def rows(cfg, n=8, policy_version=0):
    rng = np.random.default_rng(0)
    schema = schemas_without_weights(cfg).transitions
    arrays = {}
    for name, spec in schema.arrays.items():
        shape = [n if d == wire.BATCH else d for d in spec.shape]
        arrays[name] = np.zeros(shape, spec.dtype) if name != "history" else \
            rng.uniform(-1, 1, shape).astype(spec.dtype)
    arrays["policy_version"][:] = policy_version
    return arrays


def batch(cfg, seq, first_batch=False, n=8, **kw):
    return wire.Message("bagsac.transitions", {"seq": seq, "first_batch": first_batch},
                        rows(cfg, n, **kw), origin="actor-0")


def test_a_replayed_batch_is_refused_and_moves_no_count(cfg):
    intake = Intake(cfg)
    for seq in (0, 8, 16):
        intake.take(batch(cfg, seq, first_batch=seq == 0))
    with pytest.raises(wire.WireError, match=r"^rows 0..7 repeat rows already taken \(the next is row 24\): a replay"):
        intake.take(batch(cfg, 0))
    assert intake.next_row["actor-0"] == 24 and intake.received["actor-0"] == 24
    intake.take(batch(cfg, 24))  # the sender's real rows still get in


def test_a_restart_starts_no_lower_than_the_learners_count_less_the_rows_in_flight(cfg):
    intake, slack = Intake(cfg), rows_in_flight(cfg)
    intake.take(batch(cfg, 1000, first_batch=True), learner_rows=1000)  # joined a run under way
    with pytest.raises(wire.WireError, match=rf"^a restart at row 0, below .* \({1000 - slack}\)"):
        intake.take(batch(cfg, 0, first_batch=True), learner_rows=1000)
    with pytest.raises(wire.WireError, match="a replay"):  # not marked as a restart
        intake.take(batch(cfg, 1000 - slack), learner_rows=1000)
    assert intake.take(batch(cfg, 1000 - slack, first_batch=True), learner_rows=1000) is not None
    assert intake.next_row["actor-0"] == 1000 - slack + 8


def test_a_forged_jump_ahead_is_refused_so_real_rows_are_no_replays(cfg):
    intake, limit = Intake(cfg), 2 * rows_in_flight(cfg)
    intake.take(batch(cfg, 0, first_batch=True))
    with pytest.raises(wire.WireError, match="jump ahead of row 400"):
        intake.take(batch(cfg, 400 + limit + 1), learner_rows=400)
    assert intake.next_row["actor-0"] == 8
    # rows lost on the way, with the learner's count a moment old: taken
    assert intake.take(batch(cfg, 400 + limit), learner_rows=400) is not None


def test_a_receiver_that_missed_rows_follows_the_learners_count(cfg):
    """A receiver cut off for a while (its own link down in a router restart) has an old last
    row; the learner's count says how far the sender really got."""
    intake = Intake(cfg)
    intake.take(batch(cfg, 0, first_batch=True))
    assert intake.take(batch(cfg, 3000), learner_rows=2990) is not None


def test_both_receivers_refuse_a_policy_version_the_learner_never_published(cfg):
    learner_updates, progress_version = 900, 880
    forged = batch(cfg, 0, first_batch=True, policy_version=10**9)
    for newest in (learner_updates, progress_version + version_slack(cfg)):  # learner, ensemble
        with pytest.raises(wire.WireError, match="policy_version 1000000000 is ahead"):
            Intake(cfg).take(forged, newest=newest)
    real = batch(cfg, 0, first_batch=True, policy_version=learner_updates)
    assert Intake(cfg).take(real, newest=progress_version + version_slack(cfg)) is not None


def test_a_lambda_from_the_future_is_refused_and_the_staleness_wait_still_triggers(cfg):
    inserted, pending, lambda_step = 1000, 40, 700
    assert "beyond the" in lambda_ahead(cfg.train.total_steps, inserted, pending, cfg)
    limit = inserted + pending + cfg.cluster.actors * rows_in_flight(cfg)
    assert lambda_ahead(limit, inserted, pending, cfg) == ""
    assert "beyond the" in lambda_ahead(limit + 1, inserted, pending, cfg)
    # refused, it leaves the learner's newest lambda step where it was: the wait still triggers
    assert lambda_too_old(inserted, lambda_step, 256, cfg.guidance.warmup_steps)


def _open(run_dir: Path, name: str) -> zenoh.Session:
    """A session with `name`'s credentials, once the run's router listens (its credentials are
    written before it starts)."""
    return open_session([f"tcp/127.0.0.1:{PORT}"], security.saved(run_dir, name), timeout_s=120)


@pytest.mark.slow
def test_insider_probes_on_a_live_run_are_refused_by_both_receivers(tmp_path):
    run_id, steps = "insiders", 4000
    launcher = subprocess.Popen(
        [sys.executable, "-m", "services.launcher", "up", "--method", "bagsac", "--level", "moderate",
         "--steps", str(steps), "--run-id", run_id, "--runs-dir", str(tmp_path), "--port", str(PORT),
         "--refresh", "1", "--set", "train.eval_episodes=0", "--set", "sac.hidden_size=32",
         "--set", "guidance.warmup_steps=300"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    run_dir, keys = tmp_path / run_id, Keys(run_id)
    deadline = time.monotonic() + 180
    while security.saved(run_dir, LAUNCHER) is None and time.monotonic() < deadline:
        time.sleep(0.5)
    assert security.saved(run_dir, LAUNCHER) is not None, "the launcher wrote no credentials"
    watcher = _open(run_dir, LAUNCHER)

    def statuses():
        replies = [json.loads(r.ok.payload.to_bytes()) for r in watcher.get(keys.all_status, timeout=2.0) if r.ok]
        return {f"{b['service']}-{b['instance']}": b for b in replies}

    def learner_steps():
        return statuses().get("learner-0", {}).get("env_steps", 0)
    while learner_steps() < 1200:
        assert launcher.poll() is None and time.monotonic() < deadline, "the run never got going"
        time.sleep(0.5)
    cfg = from_dict(json.loads((run_dir / "config.json").read_text()))
    schemas = schemas_without_weights(cfg)
    actor0, ensemble = _open(run_dir, "actor-0"), _open(run_dir, "ensemble-0")

    def put_rows(seq, first_batch=False, **kw):
        actor0.put(keys.transitions("actor-0"), wire.encode(
            schemas.transitions, {"sender": "actor-0", "seq": seq, "first_batch": first_batch},
            rows(cfg, **kw)), congestion_control=zenoh.CongestionControl.BLOCK)
    put_rows(0)  # a replay
    put_rows(0, first_batch=True)  # a restart far below the learner's count
    put_rows(schemas.transitions.ranges["seq"][1] - 8)  # a jump ahead
    put_rows(0, policy_version=10**9)  # a policy version never published
    actor0.put(keys.transitions("actor-0"), b"\x00" * (20 * 2**20),  # over the cap
               congestion_control=zenoh.CongestionControl.BLOCK)
    ensemble.put(keys.lam, wire.encode(schemas.lam, {  # a lambda_t from the future
        "sender": "ensemble-0", "env_step": steps, "lambda": 0.5, "u": 1.0, "u_lo": None,
        "u_hi": None, "calibrated": True}, {}), congestion_control=zenoh.CongestionControl.BLOCK)
    status = settled(statuses, lambda st: drops_of_receivers(st) == {"learner-0": 6, "ensemble-0": 5})
    out, _ = launcher.communicate(timeout=600)
    for s in (watcher, actor0, ensemble):
        s.close()

    assert launcher.returncode == 0, out[-3000:]
    assert status["learner-0"]["dropped"] == {"transitions/actor-0": 5, "lambda": 1}
    assert status["ensemble-0"]["dropped"] == {"transitions/actor-0": 5}
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "done" and summary["env_steps"] == steps
    # the ensemble's count was not thrown back nor forward, and no forged lambda step was kept:
    # the lambda the learner used stayed within the lag it waits for
    assert summary["lambda_lag"]["max"] <= cfg.cluster.max_lambda_lag
    assert summary["lambda_lag"]["mean"] > -cfg.cluster.actors * rows_in_flight(cfg)
    log = (run_dir / "logs" / "learner-0.log").read_text()  # the first drop per key is told
    assert "a replay" in log and "lambda_t for env step 4000, beyond the" in log
