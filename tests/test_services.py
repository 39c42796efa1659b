"""The services' own logic on plain dicts and arrays, no zenoh: the learner's ingest, rate
control and end of run, the actor's pause and weight adoption, eval labelling, the ensemble's
per-message scoring, and weights that travel learner -> wire -> actor unchanged."""

from collections import Counter, deque

import numpy as np
import pytest
import torch

from bench.update import fixed_batch
from common.algo.guidance import AdaptiveLambda
from common.algo.rate import UpdateRatio
from common.bus import codec, wire
from common.config import GuidanceConfig, preset
from common.env.spec import dims
from common.run import builder
from common.run.acting import ActingPolicy, EvalResult
from services.actor.service import ahead_of_learner, eval_message, newest_weights
from services.context import load_policy_weights, run_schemas
from services.ensemble.service import (
    LOST_AFTER_S,
    RESEND_EVERY_S,
    lost_rows,
    missed_rows,
    resend_due,
    rewind,
    score_rows,
)
from services.learner.service import (
    FINAL_EVAL_TIMEOUT_S,
    insert_room,
    lambda_too_old,
    placement_waits,
    policy_lag,
    run_over,
    take_rows,
    wait_reason,
)
from services.schemas import schemas_without_weights


def rows(start, n):
    """A transition batch whose rewards number its rows start, start + 1, ..."""
    return {"reward": np.arange(start, start + n, dtype=np.float32),
            "policy_version": np.zeros(n, dtype=np.int64)}


def test_take_rows_takes_the_oldest_rows_and_splits_the_batch_at_the_limit():
    pending = deque([("actor-0", rows(0, 10)), ("actor-1", rows(10, 6))])
    taken = take_rows(pending, 13)
    assert [(s, b["reward"].tolist()) for s, b in taken] == [
        ("actor-0", list(range(10))), ("actor-1", [10, 11, 12])]
    assert [(s, b["reward"].tolist()) for s, b in pending] == [("actor-1", [13, 14, 15])]
    assert take_rows(pending, 0) == [] and len(pending) == 1


def test_insertion_stops_at_the_runs_total_and_at_the_next_boundary():
    assert insert_room(95, 100, (0, 0)) == 5  # no evaluation or checkpoint due
    assert insert_room(95, 100, (97, 0)) == 2  # the eval snapshot at 97 goes out first
    assert insert_room(95, 100, (0, 96)) == 1  # and so does a checkpoint
    assert insert_room(97, 100, (97, 0)) == 0  # held at the boundary until it is passed
    assert insert_room(100, 100, (0, 0)) == 0
    # the surplus: 3 batches of 10 arrive at 95 of 100 steps; 5 rows are taken, 25 are left
    pending = deque(("actor-0", rows(10 * i, 10)) for i in range(3))
    taken = take_rows(pending, insert_room(95, 100, (0, 0)))
    assert sum(len(b["reward"]) for _, b in taken) == 5
    assert sum(len(b["reward"]) for _, b in pending) == 25
    assert pending[0][1]["reward"][0] == 5


def test_policy_lag_counts_the_updates_since_the_acting_policy():
    versions = np.array([40, 38, 21])  # the actors acted with these policy versions
    assert policy_lag(40, versions).tolist() == [0, 2, 19]


def test_the_learner_waits_for_a_lambda_no_older_than_the_allowed_lag():
    assert not lambda_too_old(100, 100, 0, 0) and lambda_too_old(101, 100, 0, 0)
    assert not lambda_too_old(150, 100, 50, 0) and lambda_too_old(151, 100, 50, 0)
    # in the schedule's warmup every lambda_t is lambda_max: none is too old
    assert not lambda_too_old(799, 0, 50, warmup_steps=800)
    assert lambda_too_old(800, 0, 50, warmup_steps=800)


def test_a_waiting_learner_says_what_it_waits_for():
    # updates due but none done: lambda_t was too old
    assert wait_reason(updates=10, target=12, pending_rows=0, insert_room_now=5) == "lambda"
    # rows received but held at an evaluation or checkpoint step
    assert wait_reason(updates=12, target=12, pending_rows=8, insert_room_now=0) == "boundary"
    # nothing left to insert or to update: the actors are behind
    assert wait_reason(updates=12, target=12, pending_rows=0, insert_room_now=0) == "data"
    assert wait_reason(updates=12, target=12, pending_rows=0, insert_room_now=5) == "data"


def test_the_placement_reads_data_and_lambda_waits_as_starved_and_boundary_waits_as_held():
    assert placement_waits({"data": 1.5, "lambda": 0.25, "boundary": 4.0}) == {
        "starved_s": 1.75, "held_s": 4.0}
    assert placement_waits({"boundary": 4.0}) == {"starved_s": 0.0, "held_s": 4.0}
    assert placement_waits({}) == {"starved_s": 0.0, "held_s": 0.0}


def test_the_run_ends_with_the_last_eval_or_after_the_final_eval_timeout():
    assert not run_over(None, 1e6, 1200, 1200)  # still training
    assert not run_over(10.0, 10.0 + FINAL_EVAL_TIMEOUT_S, 600, 1200)  # waiting for eval 1200
    assert run_over(10.0, 11.0, 1200, 1200)  # the last eval is in
    assert run_over(10.0, 10.0 + FINAL_EVAL_TIMEOUT_S + 0.1, 600, 1200)  # gave up waiting
    assert run_over(10.0, 10.0, 0, 0)  # no evaluations in this run


def progress(env_step, updates, acked):
    return {"env_step": env_step, "updates": updates, "inserted": {"actor-0": acked}}


@pytest.mark.parametrize("ups", [1.0, 0.5, 2.0])
def test_an_actor_pauses_when_ahead_of_the_learner(ups):
    rate, lead = UpdateRatio(ups, learning_starts=256), 100
    caught_up = progress(2000, rate.target_updates(2000), acked=1000)
    assert not ahead_of_learner(rate, caught_up, 1000 + lead, "actor-0", lead)
    # missing acknowledgements: more than `lead` steps sent that the learner has not taken in
    assert ahead_of_learner(rate, caught_up, 1000 + lead + 1, "actor-0", lead)
    # an actor the learner has never heard from: all it sent is unacknowledged
    assert ahead_of_learner(rate, caught_up, lead + 1, "actor-9", lead)
    assert not ahead_of_learner(rate, caught_up, lead, "actor-9", lead)
    # the learner's backlog: its updates account for only the first `consumed` steps
    def updates_for(consumed):
        return int(ups * (consumed - 255))
    behind = progress(2000, updates_for(2000 - lead - 1), acked=1000)
    assert ahead_of_learner(rate, behind, 1000, "actor-0", lead)
    nearly = progress(2000, updates_for(2000 - lead + 1), acked=1000)
    assert not ahead_of_learner(rate, nearly, 1000, "actor-0", lead)


def weights_message(version):
    return wire.Message("bagsac.weights", {"policy_version": version, "env_step": 0}, {})


def test_an_actor_adopts_only_the_newest_weights_above_its_own():
    got = newest_weights([weights_message(v) for v in (7, 12, 9)], version=5)
    assert got.scalars["policy_version"] == 12
    assert newest_weights([weights_message(3), weights_message(5)], version=5) is None
    assert newest_weights([], version=0) is None


def test_an_eval_is_labelled_with_its_snapshots_env_step_and_version():
    result = EvalResult(mean_return=12.5, std_return=1.5, collision_rate=0.5, mean_speed=20.0,
                        mean_length=30.0, mean_abs_jerk=2.0, returns=[11.0, 14.0])
    scalars, arrays = eval_message({"env_step": 600, "policy_version": 345, "sender": "l"},
                                   result, seconds=3.0)
    schemas = schemas_without_weights(preset("bagsac").validate())
    msg = wire.decode(wire.encode(schemas.eval, {"sender": "actor-eval", **scalars}, arrays),
                      schemas.eval)
    assert msg.scalars["env_step"] == 600 and msg.scalars["policy_version"] == 345
    assert msg.scalars["mean_return"] == 12.5 and msg.scalars["seconds"] == 3.0
    assert msg.arrays["returns"].tolist() == [11.0, 14.0]


def test_the_ensemble_scores_each_row_from_its_warmup_origin_up_to_the_total():
    schedule = AdaptiveLambda(GuidanceConfig(mode="adaptive", warmup_steps=3))
    # joined at env step 10: its warmup is steps 10-12; the run ends at 14, so 4 rows are scored
    scored = list(score_rows(np.array([1.0, 2.0, 3.0, 2.0, 9.0]), env_step=10, total_steps=14,
                             warmup_origin=10, schedule=schedule))
    assert [(t, u) for t, u, _ in scored] == [(10, 1.0), (11, 2.0), (12, 3.0), (13, 2.0)]
    assert [lam for *_, lam in scored[:3]] == [0.5] * 3  # lambda_max through the warmup
    # then Eq. 5 on the warmup's P10 = 1.2, P90 = 2.8: u = 2 is halfway
    assert scored[3][2] == pytest.approx(0.01 + 0.49 * 0.5)
    assert list(score_rows(np.array([1.0]), 14, 14, 10, schedule)) == []  # surplus: not scored


@pytest.mark.parametrize("method", ["bagsac", "sac"])
def test_weights_published_by_the_learner_reproduce_its_policy_in_an_actor(method):
    cfg = preset(method).validate()
    learner = builder.make_learner(cfg)
    for k in range(3):
        learner.update(fixed_batch(cfg, 32, seed=k), lam=0.1)
    published = ActingPolicy(learner.policy_modules())
    schemas = run_schemas(cfg)
    payload = wire.encode(schemas.weights, {"sender": "learner-0", "policy_version": learner.updates,
                                            "env_step": 300}, codec.module_arrays(published.modules()))
    actor = builder.make_initial_policy(cfg)  # an actor process: version 0, the initial weights
    rng = np.random.default_rng(0)
    history = rng.normal(size=dims(cfg).history).astype(np.float32)
    state = rng.normal(size=dims(cfg).state).astype(np.float32) if cfg.sac.guided else None

    def actions(policy):
        out = [policy.act(history, deterministic=True)]
        torch.manual_seed(1)
        out.append(policy.act(history))
        if state is not None:
            out.append(policy.act(history, state, deterministic=True))
        return out

    assert not all(np.array_equal(a, b) for a, b in zip(actions(actor), actions(published)))
    newest = newest_weights([wire.decode(payload, schemas.weights)], actor.version)
    load_policy_weights(actor, newest.arrays, newest.scalars["policy_version"])
    assert actor.version == learner.updates == 3
    assert all(np.array_equal(a, b) for a, b in zip(actions(actor), actions(published)))
    for name, module in learner.policy_modules().items():
        mine = getattr(actor, name).state_dict()
        assert all(torch.equal(v, mine[k]) for k, v in module.state_dict().items()), name


def test_the_ensemble_counts_only_the_rows_that_never_reached_it():
    seen = Counter()
    # a fresh start: both actors' batches from row 0, interleaved, however far the learner is
    assert [missed_rows(seen, a, seq, 8) for a, seq in
            [("actor-0", 0), ("actor-1", 0), ("actor-0", 8), ("actor-1", 8)]] == [0, 0, 0, 0]
    assert seen == {"actor-0": 16, "actor-1": 16}
    # a batch lost on the way: its rows are counted once, when the next one shows the gap
    assert missed_rows(seen, "actor-0", 24, 8) == 8 and seen["actor-0"] == 32
    # a late joiner has seen nothing: every earlier row of the sender
    late = Counter()
    assert missed_rows(late, "actor-1", 400, 8) == 400 and late["actor-1"] == 408
    # a restarted actor numbers from the learner's count, below what came here: none missed
    assert missed_rows(seen, "actor-1", 10, 8) == 0 and seen["actor-1"] == 18


def test_an_ensemble_ahead_of_a_resumed_learner_counts_from_the_learners_step():
    """Its checkpoint (env step 3200) is newer than the learner's (2400): the actors send the
    rows from the learner's counts again, and lambda_t must be labelled from there."""
    inserted = {"actor-0": 1150, "actor-1": 1250}
    step, seen = rewind(3200, 2400, inserted)
    assert step == 2400 and seen == inserted
    assert missed_rows(seen, "actor-0", 1150, 8) == 0  # the actor's first batch after its restart
    assert rewind(2400, 2400, inserted) is None and rewind(800, 2400, inserted) is None


def test_the_ensemble_skips_rows_lost_on_the_way_only_after_a_quiet_spell():
    # a learner 200 rows ahead, none coming for a while: lost (e.g. in a router restart)
    assert lost_rows(1200, 1000, max_lambda_lag=64, quiet_s=LOST_AFTER_S) == 200
    # rows still arriving, or a lead within the lag the learner accepts: nothing is skipped
    assert lost_rows(1200, 1000, max_lambda_lag=64, quiet_s=LOST_AFTER_S / 2) == 0
    assert lost_rows(1064, 1000, max_lambda_lag=64, quiet_s=10 * LOST_AFTER_S) == 0
    assert lost_rows(900, 1000, max_lambda_lag=64, quiet_s=10 * LOST_AFTER_S) == 0


def test_the_ensemble_sends_its_lambda_again_only_after_a_silence_on_both_sides():
    assert not resend_due(None, 0.0, 100.0)  # nothing went out yet: nothing to send again
    assert resend_due(10.0, 5.0, 10.0 + RESEND_EVERY_S)
    assert not resend_due(10.0, 5.0, 10.0 + RESEND_EVERY_S / 2)  # sent a moment ago
    assert not resend_due(5.0, 10.0, 10.0 + RESEND_EVERY_S / 2)  # transitions still coming
    assert resend_due(5.0, 10.0, 10.0 + RESEND_EVERY_S)
