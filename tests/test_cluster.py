"""The distributed program end to end: real router, learner, ensemble, two actors and an eval
actor as separate processes on loopback, real highway-env, real rerun files read back."""

import json
import os
import subprocess
import sys
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from common.bus.keys import Keys
from common.bus.session import client_config, open_session
from common.config import preset
from common.security.access import LAUNCHER
from common.telemetry.metrics import read_metrics
from services.launcher import security
from services.launcher.__main__ import pid_alive
from tests.conftest import ON_THE_BUS, drops_of_receivers, read_rrd_scalars, settled

pytestmark = [pytest.mark.slow, ON_THE_BUS]

RUN = "it-cluster"
STEPS = 1200
# Updates start at sac.learning_starts = 256; the actors may run cluster.actor_lead = 256 env
# steps ahead of the learner's updates, so the ensemble can calibrate (at WARMUP) before the
# learner has updated at all when the warmup ends within the lead: WARMUP leaves a margin.
WARMUP = 600
PORT = 17400 + os.getpid() % 500


def plain_array(a: np.ndarray) -> dict:
    """The documented array encoding, written without the project's wire module."""
    a = np.ascontiguousarray(a)
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


def plain_batch(n=8, sender="actor-1", reward=0.5) -> bytes:
    rng = np.random.default_rng(0)
    f4 = lambda *shape: rng.uniform(-1, 1, size=shape).astype("<f4")  # noqa: E731
    arrays = {"history": f4(n, 75), "action": f4(n, 2), "reward": np.full(n, reward, "<f4"),
              "terminal": np.zeros(n, "<f4"), "next_history": f4(n, 75), "state": f4(n, 25),
              "next_state": f4(n, 25), "policy_version": np.zeros(n, "<i8"),
              "guided_step": np.zeros(n, "|u1")}
    return msgpack.packb({"schema": "bagsac.transitions", "version": 2, "sender": sender,
                          "seq": 0, "first_batch": False,
                          "arrays": {k: plain_array(v) for k, v in arrays.items()}})


def wait_for(predicate, timeout, what):
    """The first true value of `predicate()`; fails the test after `timeout` seconds."""
    result = settled(predicate, bool, timeout)
    if not result:
        raise AssertionError(f"timed out waiting for {what}")
    return result


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    argv = [sys.executable, "-m", "services.launcher", "up", "--method", "bagsac-row",
            "--level", "moderate", "--steps", str(STEPS), "--run-id", RUN, "--runs-dir", str(runs),
            "--port", str(PORT), "--refresh", "1",
            "--set", f"guidance.warmup_steps={WARMUP}", "--set", "train.eval_every=600",
            "--set", "train.eval_episodes=1", "--set", "sac.hidden_size=64",
            "--set", "env.highway_config={\"duration\": 6}"]
    launcher = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    run_dir = runs / RUN
    session = wait_for(lambda: _try_open(run_dir, LAUNCHER), 60, "the router")
    keys = Keys(RUN)
    expected = {"learner-0", "ensemble-0", "actor-0", "actor-1", "actor-eval"}

    def alive():
        names = {"-".join(str(r.ok.key_expr).split("/")[-2:])
                 for r in session.liveliness().get(keys.all_alive, timeout=1.0) if r.ok}
        return expected <= names
    wait_for(alive, 90, "all services' liveliness tokens")

    def statuses():
        replies = [json.loads(r.ok.payload.to_bytes())
                   for r in session.get(keys.all_status, timeout=2.0) if r.ok]
        return {f"{b['service']}-{b['instance']}": b for b in replies}
    wait_for(lambda: expected <= set(statuses()), 60, "every service's status")

    # Bad payloads under a service's own credentials on its own keys: dropped and counted.
    lam = {"schema": "bagsac.lambda", "version": 1, "sender": "ensemble-0", "env_step": 1,
           "u": 1.0, "u_lo": None, "u_hi": None, "calibrated": True}
    actor0, ensemble = _try_open(run_dir, "actor-0"), _try_open(run_dir, "ensemble-0")
    for payload in (b"\x00not msgpack", msgpack.packb({"schema": "bagsac.transitions", "version": 1}),
                    plain_batch(reward=1e9), plain_batch(n=0)):
        actor0.put(keys.transitions("actor-0"), payload)
    for value in (float("nan"), 1e6):
        ensemble.put(keys.lam, msgpack.packb({**lam, "lambda": value}))
    # What only the learner or another actor may send: refused by the router.
    forged = {keys.weights: msgpack.packb({"schema": "bagsac.weights", "version": 1,
                                           "sender": "learner-0", "policy_version": 10**9,
                                           "env_step": 0, "arrays": {}}),
              keys.progress: msgpack.packb({"schema": "bagsac.progress", "version": 7}),
              keys.control: msgpack.packb({"schema": "bagsac.control", "version": 1,
                                           "sender": "learner-0", "command": "stop",
                                           "reason": "forged"}),
              keys.transitions("actor-1"): plain_batch(),
              keys.transitions("outsider"): plain_batch(sender="actor-0")}
    for key, payload in forged.items():
        actor0.put(key, payload)

    def dropped_and_under_way(status):  # the bad payloads counted, a quarter of the run done
        return (drops_of_receivers(status) == {"learner-0": 6, "ensemble-0": 4}
                and status.get("learner-0", {}).get("env_steps", 0) >= STEPS // 4)
    status = settled(statuses, dropped_and_under_way)
    outsider_refused = _try_open(run_dir, None) is None
    out, _ = launcher.communicate(timeout=600)
    for s in (session, actor0, ensemble):
        s.close()
    return {"runs": runs, "run_dir": run_dir, "launcher": launcher, "output": out,
            "status": status, "outsider_refused": outsider_refused}


def _try_open(run_dir: Path, name: str | None):
    """A session as `name`, with the run's credentials (None: with none)."""
    try:
        settings = security.saved(run_dir, name) if name else None
        if name and settings is None:
            return None  # the launcher has not written them yet
        return zenoh.open(client_config([f"tcp/127.0.0.1:{PORT}"], settings))
    except (zenoh.ZError, SystemExit):
        return None


def test_a_client_without_credentials_is_refused(cluster):
    assert cluster["outsider_refused"]


def test_the_run_completes_and_reports(cluster):
    assert cluster["launcher"].returncode == 0, cluster["output"][-3000:]
    summary = json.loads((cluster["run_dir"] / "summary.json").read_text())
    assert summary["env_steps"] == STEPS
    assert summary["updates"] == STEPS - 256 + 1  # updates_per_step 1 after learning_starts
    assert summary["updates_per_env_step"] == 1.0
    assert summary["eval_seconds"] > 0  # the eval actor's time, reported by the learner
    assert f"recording: make view RUN={RUN}" in cluster["output"]


def test_the_summary_splits_the_learners_cpu_and_its_waits(cluster):
    summary = json.loads((cluster["run_dir"] / "summary.json").read_text())
    cpu = summary["learner_cpu_ms_per_update"]
    assert set(cpu) == {"update", "replay_sample", "row_lambdas", "rest"}  # bagsac-row
    assert cpu["update"] > 10 * cpu["replay_sample"] > 0 and cpu["rest"] > 0
    assert cpu["update"] > cpu["row_lambdas"] > 0
    waits = summary["learner_waits_s"]
    assert set(waits) == {"data", "lambda", "boundary"} and waits["data"] > 0
    assert sum(waits.values()) == pytest.approx(
        summary["learner_idle_fraction"] * summary["train_seconds"], abs=0.02)


def test_the_summary_holds_every_process_cpu_share(cluster):
    cpu = json.loads((cluster["run_dir"] / "summary.json").read_text())["cpu"]
    shares = {name: p["share"] for name, p in cpu["processes"].items()}
    assert set(shares) == {"router", "learner-0", "ensemble-0", "actor-0", "actor-1", "actor-eval"}
    assert all(0 <= s <= cpu["cpus"] + 0.05 for s in shares.values())
    assert shares["learner-0"] > 0.05 and shares["actor-0"] > 0.05  # both did real work
    assert cpu["total_share"] == pytest.approx(sum(shares.values()), abs=0.01)
    assert "CPU (cores busy while training" in cluster["output"]


def test_only_the_actors_own_transitions_reached_the_replay(cluster):
    inserted = cluster["status"]["learner-0"]["inserted"]
    assert set(inserted) == {"actor-0", "actor-1"} and min(inserted.values()) > 0


def test_lambda_was_published_and_used(cluster):
    steps = list(read_metrics(cluster["run_dir"] / "metrics.jsonl", "step"))
    assert cluster["status"]["learner-0"]["lambda_messages"] > 0
    used = {round(r["lambda"], 6) for r in steps}
    _, published = read_rrd_scalars(cluster["run_dir"] / "ensemble-0.rrd")["/guidance/lambda"]
    assert used <= {round(v, 6) for v in published}  # every lambda used came from the ensemble
    assert min(used) < 0.5  # and it moved off lambda_max after the warmup
    assert any(r.get("u_lo") is not None for r in steps)


def test_per_row_lambdas_came_from_the_ensembles_models(cluster):
    """bagsac-row: lambda_max for every row in the warmup; after it, each minibatch's lambda_i
    from the ensemble's published models, in [lambda_min, lambda_max] and not lambda_t."""
    steps = list(read_metrics(cluster["run_dir"] / "metrics.jsonl", "step"))
    summary = json.loads((cluster["run_dir"] / "summary.json").read_text())
    lag = summary["ensemble_models_lag"]  # models scored every calibrated minibatch, fresh enough
    assert lag["mean"] <= lag["max"] <= 256 + 100  # max_lambda_lag + ensemble_weights_every
    warm = [r for r in steps if r.get("u_lo") is None]
    calibrated = [r for r in steps if r.get("u_lo") is not None]
    assert warm and calibrated
    assert all(r["lambda_rows_mean"] == pytest.approx(0.5) for r in warm)
    means = [r["lambda_rows_mean"] for r in calibrated]
    assert all(0.01 <= m <= 0.5 for m in means)
    assert any(m != pytest.approx(r["lambda"]) for m, r in zip(means, calibrated))


def test_actors_adopted_newer_weights(cluster):
    episodes = list(read_metrics(cluster["run_dir"] / "metrics.jsonl", "episode"))
    for actor in ("actor-0", "actor-1"):  # each actor's own episodes, in the order it sent them
        versions = [e["policy_version"] for e in episodes if e["sender"] == actor]
        assert versions and versions == sorted(versions) and versions[-1] > 0, actor
    evals = list(read_metrics(cluster["run_dir"] / "metrics.jsonl", "eval"))
    # each eval scored the weights of its step: k - learning_starts + 1 updates
    assert [(e["env_step"], e["policy_version"]) for e in evals] == [(600, 345), (1200, 945)]


def test_policy_lag_is_positive_and_bounded(cluster):
    """Positive: rows are acted by weights the learner has since improved on; small: rate
    control keeps its running mean within one actor lead plus one weights interval."""
    cfg = json.loads((cluster["run_dir"] / "config.json").read_text())["cluster"]
    bound = cfg["actor_lead"] + cfg["weights_every"]
    summary = json.loads((cluster["run_dir"] / "summary.json").read_text())
    assert 0 < summary["policy_lag"] <= bound
    lags = [r["policy_lag"] for r in read_metrics(cluster["run_dir"] / "metrics.jsonl", "step")]
    assert lags and all(0 <= lag <= bound for lag in lags)


def test_rrd_files_hold_lambda_disagreement_and_returns(cluster):
    run_dir = cluster["run_dir"]
    files = sorted(p.name for p in run_dir.glob("*.rrd"))
    assert files == ["actor-0.rrd", "actor-1.rrd", "actor-eval.rrd", "ensemble-0.rrd", "learner-0.rrd"]
    ensemble = read_rrd_scalars(run_dir / "ensemble-0.rrd")
    lam_steps, lam = ensemble["/guidance/lambda"]
    assert lam_steps.tolist() == list(range(STEPS))
    assert np.all(lam[:WARMUP] == 0.5) and lam[WARMUP:].min() < 0.5
    assert "/disagreement/log10_u" in ensemble and "/disagreement/log10_u_hi" in ensemble
    assert "/returns/episode/actor-0" in read_rrd_scalars(run_dir / "actor-0.rrd")
    assert "/returns/eval" in read_rrd_scalars(run_dir / "actor-eval.rrd")
    learner = read_rrd_scalars(run_dir / "learner-0.rrd")
    assert "/loss/critic_loss" in learner and "/throughput/policy_lag" in learner
    from rerun.chunk import RrdReader
    ids = {RrdReader(str(p)).recordings()[0].recording_id for p in run_dir.glob("*.rrd")}
    assert ids == {RUN}  # one recording across all processes


def test_bad_payloads_were_dropped_and_counted_and_forged_ones_never_arrived(cluster):
    status = cluster["status"]
    learner_drops = status["learner-0"]["dropped"]
    assert learner_drops == {"transitions/actor-0": 4, "lambda": 2}
    assert status["ensemble-0"]["dropped"] == {"transitions/actor-0": 4}
    for actor in ("actor-0", "actor-1"):
        assert status[actor]["dropped"] == {}  # the forged weights and progress never came
        assert status[actor]["policy_version"] < 10**9
    logs = (cluster["run_dir"] / "logs" / "learner-0.log").read_text()
    assert logs.count("dropped a payload on bagsac/it-cluster/transitions/actor-0") == 1


def test_a_service_with_another_config_refuses_to_join(tmp_path):
    """A learner started with another history length than the run's services is refused before
    it opens anything in the run directory. The running service is the test's own status
    queryable, answering with the run's config as every service does, for as long as the
    learner takes to start."""
    port, run_id = PORT + 1, "conflict"
    cfg = preset("bagsac", "moderate")
    cfg.run_id, cfg.runs_dir, cfg.cluster.secure = run_id, str(tmp_path), False
    config_path = tmp_path / "config.json"
    config_path.write_text(json.dumps(cfg.validate().to_dict()))
    endpoint, keys = f"tcp/127.0.0.1:{port}", Keys(run_id)
    router = subprocess.Popen([sys.executable, "-m", "services.router", "--listen", endpoint],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    session = open_session([endpoint], timeout_s=60)
    status = json.dumps({"service": "ensemble", "instance": "0", "ready": True, "config": cfg.to_dict()})
    queryable = session.declare_queryable(keys.status("ensemble", "0"),
                                          lambda query: query.reply(keys.status("ensemble", "0"), status))
    try:
        proc = subprocess.run([sys.executable, "-m", "services.learner", "--config", str(config_path),
                               "--connect", endpoint, "--set", "pomdp.history_length=2"],
                              capture_output=True, text=True, timeout=120)
    finally:
        queryable.undeclare()
        session.close()
        router.terminate()
        router.wait(timeout=30)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        "config error: learner-0 refuses to join run conflict: pomdp.history_length: 2 here, 3 in "
        "ensemble-0")
    assert not (tmp_path / run_id).exists()


def test_nothing_is_left_running(cluster):
    pids = json.loads((cluster["run_dir"] / "pids.json").read_text())
    assert set(pids) == {"router", "learner-0", "ensemble-0", "actor-0", "actor-1", "actor-eval"}
    assert not [name for name, pid in pids.items() if pid_alive(pid)]
    for name in pids:
        if name != "router":
            assert "stopped (" in (cluster["run_dir"] / "logs" / f"{name}.log").read_text()
