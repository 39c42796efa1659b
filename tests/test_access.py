"""The run's bus on a real router with `make up`'s credentials and access rules: who may
connect, and who may put, subscribe, answer status and declare liveliness on which key."""

import os
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from common.bus.keys import Keys
from common.bus.session import REFUSED, client_config, open_session
from common.security.access import LAUNCHER
from services.launcher.__main__ import router_command, service_commands
from services.launcher.security import prepare
from tests.conftest import ON_THE_BUS, settled, small_config

pytestmark = ON_THE_BUS

PORT = 18500 + os.getpid() % 150
ENDPOINT = f"tcp/127.0.0.1:{PORT}"


@pytest.fixture(scope="module")
def bus(tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    cfg = small_config("bagsac", runs)
    run_dir = runs / cfg.run_id
    security = prepare(run_dir, cfg)
    log = (runs / "router.log").open("w")
    router = subprocess.Popen(router_command(ENDPOINT, security), stdout=log, stderr=subprocess.STDOUT)
    sessions = {}

    def session(name):
        if name not in sessions:
            sessions[name] = open_session([ENDPOINT], security.settings(name), timeout_s=30)
        return sessions[name]
    try:
        session(LAUNCHER)  # the router is up
        yield {"cfg": cfg, "run_dir": run_dir, "security": security, "session": session,
               "keys": Keys(cfg.run_id)}
    finally:
        for s in sessions.values():
            s.close()
        router.terminate()
        router.wait(timeout=10)


def collect(session, key):
    got = []
    sub = session.declare_subscriber(key, lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
    return got, sub


def test_a_client_without_credentials_or_with_a_wrong_password_cannot_connect(bus):
    with pytest.raises(zenoh.ZError):
        zenoh.open(client_config([ENDPOINT]))
    forged = {**bus["security"].settings("actor-0"), "transport/auth/usrpwd/password": "guess"}
    with pytest.raises(zenoh.ZError):
        zenoh.open(client_config([ENDPOINT], forged))


def test_a_refused_connection_says_so_in_one_line_naming_the_router_log(bus):
    with pytest.raises(SystemExit) as exc:
        open_session([ENDPOINT], None, timeout_s=0.5, router_log="runs/x/logs/router.log")
    assert REFUSED in str(exc.value) and "runs/x/logs/router.log" in str(exc.value)
    assert "\n" not in str(exc.value)


def test_an_actor_cannot_put_what_belongs_to_the_learner_ensemble_or_another_actor(bus):
    keys, session = bus["keys"], bus["session"]
    actor0, actor1, learner = session("actor-0"), session("actor-1"), session("learner-0")
    at_actor1 = {k: collect(actor1, k) for k in (keys.weights, keys.progress, keys.control)}
    at_learner = {k: collect(learner, k) for k in (keys.lam, keys.all_transitions, keys.all_episodes)}
    time.sleep(0.5)
    forged = [keys.weights, keys.progress, keys.control, keys.lam, keys.eval_snapshots,
              keys.eval, keys.transitions("actor-1"), keys.episodes("actor-1"),
              keys.transitions("outsider")]
    for key in forged:
        actor0.put(key, b"forged")
        actor0.declare_publisher(key).put(b"forged")
    learner.put(keys.weights, b"real")  # positive controls: the rightful senders get through
    session("ensemble-0").put(keys.lam, b"real")
    actor0.put(keys.transitions("actor-0"), b"real")
    received = {k: got for k, (got, _) in {**at_actor1, **at_learner}.items()}
    settled(lambda: received, lambda r: all(r[k] for k in (keys.weights, keys.lam, keys.all_transitions)), 10)
    time.sleep(0.2)  # and a moment for any forged put let through: all went before the real ones
    assert received[keys.weights] == [(keys.weights, b"real")]
    assert received[keys.lam] == [(keys.lam, b"real")]
    assert received[keys.all_transitions] == [(keys.transitions("actor-0"), b"real")]
    assert received[keys.progress] == received[keys.control] == received[keys.all_episodes] == []


def test_only_a_service_itself_answers_on_its_status_key_and_holds_its_token(bus):
    keys, session = bus["keys"], bus["session"]
    actor0 = session("actor-0")
    def answer(key):
        return lambda query: query.reply(key, b"fake")
    fake = [actor0.declare_queryable(keys.status(s, i), answer(keys.status(s, i)))
            for s, i in (("learner", "0"), ("actor", "1"), ("actor", "0"))]
    tokens = [actor0.liveliness().declare_token(keys.alive(s, i))
              for s, i in (("learner", "0"), ("actor", "0"))]
    time.sleep(0.5)
    launcher = session(LAUNCHER)
    replies = {str(r.ok.key_expr) for r in launcher.get(keys.all_status, timeout=1.5) if r.ok}
    assert replies == {keys.status("actor", "0")}  # its own status only
    alive = {str(r.ok.key_expr) for r in launcher.liveliness().get(keys.all_alive, timeout=1.5) if r.ok}
    assert alive == {keys.alive("actor", "0")}
    for entity in fake + tokens:
        entity.undeclare()


def test_credentials_are_private_and_each_service_gets_only_its_own(bus):
    security, run_dir = bus["security"], bus["run_dir"]
    secrets = run_dir / "secrets"
    assert secrets.stat().st_mode & 0o777 == 0o700
    assert all(p.stat().st_mode & 0o777 == 0o600 for p in secrets.iterdir())
    commands = service_commands(bus["cfg"], run_dir / "config.json", ENDPOINT, None, bus=security)
    for name, argv in commands.items():
        named = [a for a in argv if str(secrets) in a]
        assert named == [str(security.credentials[name])], (name, argv)
    repo = Path(__file__).resolve().parents[1]
    ignored = subprocess.run(["git", "check-ignore", "-q", "runs/x/secrets/learner-0.json"], cwd=repo)
    assert ignored.returncode == 0  # never committed
