"""GRU-SAC: the sequence replay's subsequences and masks, the update's masking and successor
states, and the actors' hidden state (reset at every episode's start, carried per env)."""

import numpy as np
import pytest
import torch

from common.algo.gru_sac import GRUSACLearner, RecurrentActor, masked_mean
from common.algo.sequence_replay import SequenceReplay
from common.config import ConfigError, preset
from common.run import builder
from common.run.acting import ActingPolicy, EnvLoop, RecurrentMemory
from services.learner.service import stream_of
from tests.conftest import small_config

COLUMNS = {"step": (), "first": ()}


def stream_rows(steps, episode_starts):
    """Rows numbered `steps`, `first` set at `episode_starts`."""
    steps = np.asarray(steps, dtype=np.float32)
    return {"step": steps, "first": np.isin(steps, episode_starts).astype(np.float32)}


def test_subsequences_are_consecutive_steps_of_one_stream_masked_after_an_episode_end():
    replay = SequenceReplay(200, COLUMNS, streams=2, length=4, seed=0)
    # stream 0 holds steps 0..49 (episodes start at 0, 10, 13), stream 1 steps 1000..1049
    a, b = stream_rows(range(50), [0, 10, 13]), stream_rows(range(1000, 1050), [1000])
    for k in range(0, 50, 5):  # interleaved batches, as two actors' messages arrive
        replay.add_batch({n: np.concatenate([a[n][k:k + 5], b[n][k:k + 5]]) for n in a},
                         np.repeat([0, 1], 5))
    batch = replay.sample(4 * 3000)
    steps, mask = batch["step"], batch["mask"]
    assert steps.shape == mask.shape == (4, 3000)
    assert (np.diff(steps, axis=0) == 1).all()  # consecutive, within one stream
    assert ((steps[0] < 50) | (steps[0] >= 1000)).all()
    for col in range(3000):
        kept = steps[mask[:, col] == 1, col]
        later_starts = [s for s in (10, 13) if steps[0, col] < s <= steps[-1, col]]
        assert kept[0] == steps[0, col] and kept[-1] == (later_starts[0] - 1 if later_starts
                                                         else steps[-1, col])
    starts = set(steps[0].astype(int))
    assert starts == set(range(47)) | set(range(1000, 1047))  # every possible start is drawn


def test_a_wrapped_ring_keeps_the_order_and_a_short_stream_is_masked_past_its_end():
    replay = SequenceReplay(20, COLUMNS, streams=2, length=4, seed=1)
    replay.add_batch(stream_rows(range(25), [0]), 0)  # a ring of 10 keeps steps 15..24
    replay.add_batch(stream_rows([500, 501], [500]), 1)
    batch = replay.sample(4 * 300)
    long = batch["step"][0] < 500
    assert set(batch["step"][0, long].astype(int)) == set(range(15, 22))
    assert (np.diff(batch["step"][:, long], axis=0) == 1).all()
    short = batch["mask"][:, ~long]
    assert (short[:2] == 1).all() and (short[2:] == 0).all()  # only two steps exist


def test_the_learner_maps_each_actors_env_to_its_own_stream():
    cfg = preset("gru-sac")
    cfg.cluster.actors, cfg.cluster.envs_per_actor = 3, 2
    assert stream_of("actor-2", np.array([0, 1, 1], dtype=np.uint8), cfg).tolist() == [4, 5, 5]


def sequence_batch(cfg, seed=0):
    L, n = cfg.recurrent.sequence_length, cfg.sac.batch_size // cfg.recurrent.sequence_length
    g = torch.Generator().manual_seed(seed)
    batch = {"history": torch.randn(L, n, 25, generator=g) * 0.3,
             "next_history": torch.randn(L, n, 25, generator=g) * 0.3,
             "action": torch.rand(L, n, 2, generator=g) * 2 - 1,
             "prev_action": torch.rand(L, n, 2, generator=g) * 2 - 1,
             "reward": torch.rand(L, n, generator=g), "prev_reward": torch.rand(L, n, generator=g),
             "terminal": torch.zeros(L, n), "first": torch.zeros(L, n), "mask": torch.ones(L, n)}
    return batch


def parameters(learner):
    return {f"{name}.{k}": v.clone() for name, m in learner.modules().items()
            for k, v in m.state_dict().items()}


def test_masked_steps_change_nothing_in_an_update():
    """Steps after a subsequence's first episode end are filler: any values there give the
    same update, bit for bit."""
    cfg = preset("gru-sac").validate()
    batch = sequence_batch(cfg)
    batch["mask"][10:, :5] = 0.0
    garbage = {k: v.clone() for k, v in batch.items()}
    for name in ("history", "next_history", "action", "prev_action", "reward", "prev_reward"):
        garbage[name][10:, :5] = torch.randn_like(garbage[name][10:, :5]) * 5
    results = []
    for b in (batch, garbage):
        torch.manual_seed(0)
        learner = GRUSACLearner(cfg)
        torch.manual_seed(1)
        metrics = dict(learner.update(b))
        results.append((metrics, parameters(learner)))
    assert results[0][0] == results[1][0]
    assert all(torch.equal(results[0][1][k], results[1][1][k]) for k in results[0][1])
    # and a kept step does matter
    garbage["history"][3, 0] += 1.0
    torch.manual_seed(0)
    learner = GRUSACLearner(cfg)
    torch.manual_seed(1)
    assert dict(learner.update(garbage))["critic_loss"] != results[0][0]["critic_loss"]


def test_masked_mean_counts_only_kept_steps():
    x, mask = torch.tensor([[1.0, 2.0], [3.0, 100.0]]), torch.tensor([[1.0, 1.0], [1.0, 0.0]])
    assert masked_mean(x, mask).item() == pytest.approx(2.0)


def test_a_successor_state_is_one_more_step_of_the_gru_on_the_steps_own_next_inputs():
    cfg = preset("gru-sac").validate()
    batch = sequence_batch(cfg)
    encoder = GRUSACLearner(cfg).control.encoder
    with torch.no_grad():
        h, _ = encoder(batch["history"], batch["prev_action"], batch["prev_reward"])
        succ = encoder.successors(h, batch["next_history"], batch["action"], batch["reward"])
        j = 5  # by hand: run the GRU over steps 0..j, then on (o_{j+1}, a_j, r_j)
        obs = torch.cat([batch["history"][:j + 1], batch["next_history"][j:j + 1]])
        prev_a = torch.cat([batch["prev_action"][:j + 1], batch["action"][j:j + 1]])
        prev_r = torch.cat([batch["prev_reward"][:j + 1], batch["reward"][j:j + 1]])
        full, _ = encoder(obs, prev_a, prev_r)
    torch.testing.assert_close(succ[j], full[-1], rtol=1e-5, atol=1e-6)


def test_the_critic_regresses_onto_eq1_from_the_successor_states():
    """By hand: y_j = r_j + gamma (1 - d_j)(min Q'(h'_j, a') - alpha log pi(a'|h'_j)),
    a' ~ pi(.|h'_j), with h'_j the successor states of the actor and of the target critic."""
    cfg = preset("gru-sac").validate()
    learner = GRUSACLearner(cfg)
    batch = sequence_batch(cfg)
    batch["terminal"][7] = 1.0
    inputs = (batch["history"], batch["prev_action"], batch["prev_reward"])
    successor_inputs = (batch["next_history"], batch["action"], batch["reward"])
    torch.manual_seed(3)  # the next action's noise: the update's first draw
    with torch.no_grad():
        actor = learner.control.encoder
        next_action, next_logp, _ = learner.control.head(
            actor.successors(actor(*inputs)[0], *successor_inputs))
        target = learner.critic_target.encoder
        q1_next, q2_next = learner.critic_target.heads(
            target.successors(target(*inputs)[0], *successor_inputs), next_action)
        alpha = cfg.sac.init_alpha
        y = batch["reward"] + cfg.sac.gamma * (1 - batch["terminal"]) * (
            torch.min(q1_next, q2_next) - alpha * next_logp)
        q1, q2 = learner.critic.heads(learner.critic.encoder(*inputs)[0], batch["action"])
        expected = ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()
    torch.manual_seed(3)
    assert learner.update(batch)["critic_loss"] == pytest.approx(expected.item(), rel=1e-5)


def test_the_update_moves_the_actor_and_the_critic_and_the_target_slowly():
    cfg = preset("gru-sac").validate()
    learner = GRUSACLearner(cfg)
    before = parameters(learner)
    metrics = learner.update(sequence_batch(cfg))
    after = parameters(learner)
    assert all(np.isfinite(v) for v in metrics.values())
    for prefix in ("control.encoder.gru", "control.head", "critic.encoder.gru", "critic.heads"):
        assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith(prefix))
    moved = max((before[k] - after[k]).abs().max().item() for k in before if k.startswith("critic_target"))
    assert 0 < moved < 1e-4  # Polyak, tau 0.005


def test_the_actor_resets_its_hidden_state_at_every_episodes_start(tmp_path):
    cfg = small_config("gru-sac", tmp_path, steps=100, env__highway_config={"duration": 3})
    policy = ActingPolicy(builder.make_learner(cfg).policy_modules())
    loop = EnvLoop(builder.make_actor_env(cfg), policy, cfg)
    seen, act = [], policy.act_recurrent
    policy.act_recurrent = lambda *args, **kw: (seen.append(args[3]), act(*args, **kw))[1]
    transitions = [loop.step()[0] for _ in range(40)]
    firsts = [t["first"] for t in transitions]
    assert firsts[0] == 1.0 and 3 <= sum(firsts) < 40  # several short episodes
    for hidden, t, previous in zip(seen, transitions, [None] + transitions):
        if t["first"]:
            assert hidden is None and not t["prev_action"].any() and t["prev_reward"] == 0.0
        else:
            assert hidden is not None
            assert np.array_equal(t["prev_action"], previous["action"])
            assert t["prev_reward"] == previous["reward"]


def test_episodes_evaluated_together_keep_hidden_states_of_their_own():
    cfg = preset("gru-sac").validate()
    policy = ActingPolicy({"control": RecurrentActor(25, 2, cfg)})
    g = np.random.default_rng(0)
    obs = g.normal(size=(6, 3, 25)).astype(np.float32)  # 6 steps of 3 episodes
    together = RecurrentMemory(policy)
    alone = [RecurrentMemory(policy) for _ in range(3)]
    for t in range(6):
        both = together.act([0, 1, 2], obs[t])
        for i in range(3):
            single = alone[i].act([i], obs[t, i:i + 1])
            np.testing.assert_allclose(both[i], single[0], rtol=1e-5, atol=1e-6)
            alone[i].observe(i, single[0], 0.1 * t)
            together.observe(i, both[i], 0.1 * t)


@pytest.mark.parametrize("field, value", [("sac.update", "compiled"), ("pomdp.history_length", 3),
                                          ("recurrent.sequence_length", 48)])
def test_gru_sac_config_is_checked(field, value):
    cfg = preset("gru-sac")
    section, name = field.split(".")
    setattr(getattr(cfg, section), name, value)
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        cfg.validate()


def test_a_resumed_env_loop_carries_on_with_the_same_hidden_state(tmp_path):
    cfg = small_config("gru-sac", tmp_path, steps=100, env__highway_config={"duration": 4})
    policy = ActingPolicy(builder.make_learner(cfg).policy_modules())
    first = EnvLoop(builder.make_actor_env(cfg), policy, cfg)
    for _ in range(13):
        first.step()
    saved = first.state_dict()
    second = EnvLoop(builder.make_actor_env(cfg), policy, cfg)
    second.load_state_dict(saved)
    assert torch.equal(second.memory, first.memory)
    torch.manual_seed(5)
    a, _ = first.step()
    torch.manual_seed(5)
    b, _ = second.step()
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_an_interrupted_serial_gru_sac_run_resumes_to_exactly_the_uninterrupted_records(tmp_path):
    """The sequence replay, the learner and the env loop's hidden state through a checkpoint."""
    from common.telemetry.metrics import read_metrics
    from services.serial.trainer import SerialTrainer

    def config(root):
        return small_config("gru-sac", root, steps=240, train__checkpoint_every=110,
                            train__eval_every=120, recurrent__gru_size=32,
                            env__highway_config={"duration": 6})

    def records(run_dir):
        return [{k: v for k, v in r.items() if k != "wall"} for r in read_metrics(run_dir / "metrics.jsonl")
                if r["kind"] != "summary"]

    whole = SerialTrainer(config(tmp_path / "whole"), quiet=True)
    whole.run()
    cut = SerialTrainer(config(tmp_path / "cut"), quiet=True)
    while cut.t < 170:  # past the checkpoint at 110 (mid-episode), then dropped unfinished
        cut._step()
    cut.close()
    resumed = SerialTrainer(config(tmp_path / "cut"), quiet=True, resume=True)
    resumed.run()
    assert records(resumed.run_dir) == records(whole.run_dir)
