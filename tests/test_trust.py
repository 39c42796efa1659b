"""No trust in a message's own claims: values within the env's and the method's bounds, no
zero-row batches, identity from the key, bounded drop counts and log lines, bounded inboxes,
and no actor beyond its share of the run's steps."""

import os
import time

import msgpack
import numpy as np
import pytest
import zenoh

from common.algo.guidance import schedule_class
from common.bus import wire
from common.bus.bounds import actor_share
from common.bus.intake import Intake
from common.bus.keys import Keys
from common.bus.session import (
    LOG_BURST,
    MAX_DROP_BUCKETS,
    OTHER_KEYS,
    UNKNOWN_SENDER,
    DropLog,
    Node,
    client_config,
)
from common.config import preset
from common.env.limits import reward_range
from services.context import run_schemas
from tests.conftest import ON_THE_BUS, settled

pytestmark = ON_THE_BUS

PORT = 18660 + os.getpid() % 100


@pytest.fixture(scope="module")
def cfg():
    return preset("bagsac", total_steps=1000).validate()


@pytest.fixture(scope="module")
def schemas(cfg):
    return run_schemas(cfg)


def batch(n=4, **changes):
    rng = np.random.default_rng(0)
    arrays = {"history": rng.uniform(-1, 1, (n, 75)), "action": rng.uniform(-1, 1, (n, 2)),
              "reward": rng.random(n), "terminal": np.zeros(n), "next_history": rng.uniform(-1, 1, (n, 75)),
              "state": rng.uniform(-1, 1, (n, 25)), "next_state": rng.uniform(-1, 1, (n, 25)),
              "policy_version": np.zeros(n), "guided_step": np.zeros(n)}
    for name, (row, value) in changes.items():
        arrays[name][row] = value
    return arrays


def lam(value=0.2, **changes):
    return {"sender": "ensemble-0", "env_step": 10, "lambda": value, "u": 0.1, "u_lo": 0.01,
            "u_hi": 0.5, "calibrated": True, **changes}


@pytest.mark.parametrize("arrays, reason", [
    (batch(history=(0, 1e30)), "array history: values in"),
    (batch(next_history=(1, -5.0)), "array next_history: values in"),
    (batch(state=(0, 1.5)), "array state: values in"),
    (batch(reward=(2, 1e9)), "array reward: values in"),
    (batch(reward=(2, -0.5)), "array reward: values in"),
    (batch(action=(0, 1.01)), "array action: values in"),
    (batch(terminal=(0, 2.0)), "array terminal: values in"),
    (batch(policy_version=(0, -1)), "array policy_version: values in"),
    (batch(n=0), "a batch of zero rows"),
])
def test_transitions_outside_the_env_bounds_are_refused(schemas, arrays, reason):
    payload = wire.encode(schemas.transitions, {"sender": "actor-0", "seq": 0, "first_batch": True}, arrays)
    with pytest.raises(wire.WireError, match=reason):
        wire.decode(payload, schemas.transitions)


@pytest.mark.parametrize("scalars, reason", [
    (lam(1e6), "field 'lambda': 1000000.0 outside"), (lam(-1e6), "field 'lambda'"),
    (lam(0.005), "field 'lambda'"), (lam(u_hi=-1.0), "field 'u_hi'"),
    (lam(env_step=10**9), "field 'env_step'"),
])
def test_lambda_outside_the_schedule_range_is_refused(schemas, scalars, reason):
    with pytest.raises(wire.WireError, match=reason):
        wire.decode(wire.encode(schemas.lam, scalars, {}), schemas.lam)
    assert wire.decode(wire.encode(schemas.lam, lam(0.5), {}), schemas.lam).scalars["lambda"] == 0.5


def test_bounds_follow_the_env_and_the_method(cfg):
    assert reward_range(cfg.env) == (0.0, 1.0)  # highway-env's normalised reward
    raw = preset("bagsac")
    raw.env.highway_config = {"normalize_reward": False}
    assert reward_range(raw.env) == (-1.0, 0.5)  # collision -1; lane 0.1 + speed 0.4
    assert schedule_class(cfg.guidance).lambda_range(cfg.guidance) == (0.01, 0.5)
    assert schedule_class(preset("fixed").guidance).lambda_range(preset("fixed").guidance) == (0.01, 0.01)
    assert schedule_class(preset("sac").guidance).lambda_range(preset("sac").guidance) == (0.0, 0.0)


def test_drop_counts_and_log_lines_stay_bounded_under_fresh_sender_names(capsys):
    log = DropLog("learner-0", "bagsac/r/")
    for i in range(20_000):
        log.drop(f"bagsac/r/transitions/fresh-{i}", "bad")
    assert log.total == 20_000 and len(log.counts) == MAX_DROP_BUCKETS + 1
    assert log.counts[OTHER_KEYS] == 20_000 - MAX_DROP_BUCKETS
    assert len(capsys.readouterr().err.splitlines()) == LOG_BURST


def test_a_sender_gets_its_share_and_no_more(cfg):
    intake, share = Intake(cfg), actor_share(cfg)
    assert share == 750  # 1.5 x 1000 steps / 2 actors
    rows = {k: np.asarray(v) for k, v in batch(n=500).items()}

    def msg(seq, origin="actor-0"):
        return wire.Message("t", {"seq": seq, "first_batch": seq == 0}, rows, origin=origin)
    assert len(intake.take(msg(0))["reward"]) == 500
    assert len(intake.take(msg(500))["reward"]) == 250  # cut at the share
    assert intake.take(msg(1000)) is None
    assert intake.over_share == {"actor-0": 250 + 500} and intake.received == {"actor-0": 750}
    assert len(intake.take(msg(0, "actor-1"))["reward"]) == 500  # each actor has its own share


def test_a_policy_version_ahead_of_the_learner_is_refused(cfg):
    arrays = {k: np.asarray(v) for k, v in batch(policy_version=(3, 41)).items()}
    msg = wire.Message("t", {"seq": 0, "first_batch": True}, arrays, origin="actor-0")
    with pytest.raises(wire.WireError, match="policy_version 41 is ahead of the learner's 40"):
        Intake(cfg).take(msg, newest=40)
    assert Intake(cfg).take(msg, newest=41) is not None


@pytest.fixture(scope="module")
def router():
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", f'["tcp/127.0.0.1:{PORT}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    yield [f"tcp/127.0.0.1:{PORT}"]
    session.close()


@pytest.fixture
def sessions(router):
    opened = [zenoh.open(client_config(router)) for _ in range(2)]
    yield opened
    for s in opened:
        s.close()


def test_the_sender_is_the_key_not_the_payload(sessions, schemas):
    sender, receiver = sessions
    keys = Keys("trust")
    node = Node(receiver, keys, "learner", "0", dict)
    box = node.inbox(keys.all_transitions, schemas.transitions, 16, senders={"actor-0", "actor-1"})
    time.sleep(0.3)
    claim = wire.encode(schemas.transitions, {"sender": "actor-0", "seq": 0, "first_batch": True}, batch())
    sender.put(keys.transitions("actor-1"), claim)
    sender.put(keys.transitions("outsider"), claim)
    messages = []

    def drops_after_draining():
        messages.extend(box.drain())
        return node.drops.counts
    settled(drops_after_draining, lambda counts: UNKNOWN_SENDER in counts, 10)  # the last one sent
    assert [m.origin for m in messages] == ["actor-1"]
    assert node.drops.counts == {UNKNOWN_SENDER: 1}
    node.close()


def test_latest_only_inboxes_keep_the_newest_and_never_hold_back(sessions, schemas):
    sender, receiver = sessions
    keys = Keys("trust")
    node = Node(receiver, keys, "actor", "0", dict)
    box = node.inbox(keys.eval, schemas.control, 2, latest_only=True)
    probe: list[bytes] = []
    probe_sub = receiver.declare_subscriber(keys.lam, lambda s: probe.append(s.payload.to_bytes()))
    time.sleep(0.3)
    for i in range(10):
        sender.put(keys.eval, wire.encode(schemas.control, {"sender": "x", "command": "c",
                                                            "reason": str(i)}, {}))
    sender.put(keys.lam, b"probe")
    settled(lambda: probe, bool, 10)  # sent after the ten
    assert probe == [b"probe"]  # the ring dropped the oldest rather than stall the session
    assert [m.scalars["reason"] for m in box.drain()] == ["9"]
    probe_sub.undeclare()
    node.close()


def test_a_full_inbox_holds_back_the_rest_instead_of_growing(sessions, schemas):
    """A FIFO inbox of 4 with 12 waiting: zenoh stops delivering to that session (a probe on
    another key waits too) until the inbox is drained; nothing is lost."""
    sender, receiver = sessions
    keys = Keys("trust")
    node = Node(receiver, keys, "learner", "0", dict)
    box = node.inbox(keys.eval, schemas.control, 4)
    probe: list[bytes] = []
    probe_sub = receiver.declare_subscriber(keys.lam, lambda s: probe.append(s.payload.to_bytes()))
    time.sleep(0.3)
    payload = wire.encode(schemas.control, {"sender": "x", "command": "c", "reason": "r"}, {})
    for _ in range(12):
        sender.put(keys.eval, payload)
    sender.put(keys.lam, msgpack.packb("probe"))
    time.sleep(0.5)
    assert probe == []  # held back behind the full inbox
    got = []
    deadline = time.monotonic() + 5
    while (len(got) < 12 or not probe) and time.monotonic() < deadline:
        got += box.drain()
        time.sleep(0.05)
    assert len(got) == 12 and probe
    probe_sub.undeclare()
    node.close()
