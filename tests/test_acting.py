"""The acting side on real highway-env: which actor acts on which step, and what evaluation
reads (the deterministic control actor on o_t, one seeded scenario per episode)."""

import numpy as np
import pytest
import torch

from common.config import preset
from common.env.pomdp import PomdpEnv
from common.env.spec import dims
from common.run.acting import ActingPolicy, EnvLoop, evaluate
from common.run.builder import make_initial_policy


class RecordingPolicy(ActingPolicy):
    """Records, for each action, whether it was given the state and whether it was deterministic."""

    def __init__(self, policy: ActingPolicy):
        super().__init__({"control": policy.control, "guiding": policy.guiding})
        self.calls: list[tuple[bool, bool]] = []
        self.batches: list[int] = []

    def act(self, history, state=None, deterministic=False):
        self.calls.append((state is not None, deterministic))
        return super().act(history, state, deterministic)

    def act_batch(self, histories, deterministic=False):
        self.calls += [(False, deterministic)] * len(histories)
        self.batches.append(len(histories))
        return super().act_batch(histories, deterministic)


class RecordingEnv(PomdpEnv):
    """Records the seed of every reset."""

    def __init__(self, *args):
        super().__init__(*args)
        self.reset_seeds: list[int | None] = []

    def reset(self, seed=None):
        self.reset_seeds.append(seed)
        return super().reset(seed)


def config(method):
    cfg = preset(method).validate()
    cfg.env.highway_config = {"duration": 4}  # short episodes: a few cross an episode end
    cfg.train.eval_episodes = 2
    return cfg


@pytest.mark.parametrize("method", ["bagsac", "sac"])
def test_the_guiding_actor_acts_on_even_steps_and_the_control_actor_on_odd_ones(method):
    cfg = config(method)
    policy = RecordingPolicy(make_initial_policy(cfg))
    env = PomdpEnv(cfg.env, cfg.pomdp, seed=0)
    loop = EnvLoop(env, policy, cfg)
    turns, ends = [], 0
    for _ in range(30):
        turns.append(loop.guiding_turn())
        transition, finished = loop.step()
        ends += finished is not None
        assert ("state" in transition) == cfg.sac.guided
    env.close()
    assert ends >= 1  # the alternation runs on across an episode's end
    guided = [step % 2 == 0 and cfg.sac.guided for step in range(30)]
    assert turns == guided
    assert policy.calls == [(g, False) for g in guided]  # stochastic actions while training


def test_act_picks_pi_g_on_the_state_and_pi_c_on_the_history():
    cfg = preset("bagsac").validate()
    policy = make_initial_policy(cfg)
    rng = np.random.default_rng(0)
    h = rng.normal(size=dims(cfg).history).astype(np.float32)
    s = rng.normal(size=dims(cfg).state).astype(np.float32)
    with torch.no_grad():
        want_c = policy.control.deterministic(torch.from_numpy(h)[None])[0].numpy()
        want_g = policy.guiding.deterministic(torch.from_numpy(s)[None])[0].numpy()
    assert np.array_equal(policy.act(h, deterministic=True), want_c)
    assert np.array_equal(policy.act(h, s, deterministic=True), want_g)
    torch.manual_seed(0)
    sampled = policy.act(h)
    assert not np.array_equal(sampled, want_c) and np.abs(sampled).max() < 1


def test_evaluation_runs_the_deterministic_control_actor_on_o_t_only():
    cfg = config("bagsac")
    policy = RecordingPolicy(make_initial_policy(cfg))
    envs = [RecordingEnv(cfg.env, cfg.pomdp, 0) for _ in range(cfg.train.eval_episodes)]
    first = evaluate(policy, envs, cfg, base_seed=500)
    assert policy.calls and set(policy.calls) == {(False, True)}  # no state, deterministic
    assert [env.reset_seeds for env in envs] == [[500], [501]]  # one scenario per episode
    assert policy.batches[0] == 2  # both episodes in one forward while both run
    assert len(first.returns) == 2 and first.returns[0] != first.returns[1]
    again = evaluate(policy, envs, cfg, base_seed=500)
    one_env = RecordingEnv(cfg.env, cfg.pomdp, 0)
    one_at_a_time = evaluate(policy, [one_env], cfg, base_seed=500)
    for env in (*envs, one_env):
        env.close()
    assert again == first  # the same scenarios every time
    # one env plays the episodes in turn, on the same seeds; a one-row forward rounds
    # differently from a batched one, so the scores agree closely, not bit for bit
    assert one_env.reset_seeds == [500, 501] and policy.batches[-1] == 1
    assert np.allclose(one_at_a_time.returns, first.returns, rtol=1e-3)


def test_a_blackout_evaluation_splits_its_steps_by_spell():
    cfg = config("bagsac")
    cfg.pomdp.occlusion_mode, cfg.pomdp.mean_clear_steps, cfg.pomdp.mean_blind_steps = \
        "blackout", 4.0, 3.0
    policy = make_initial_policy(cfg)
    envs = [PomdpEnv(cfg.env, cfg.pomdp, 0) for _ in range(cfg.train.eval_episodes)]
    result = evaluate(policy, envs, cfg, base_seed=500)
    spells = result.spells
    steps = spells["blind_steps"] + spells["clear_steps"]
    assert steps == round(result.mean_length * cfg.train.eval_episodes)
    assert spells["blind_steps"] > 0 and spells["clear_steps"] > 0
    crashes = spells["blind_crashes"] + spells["clear_crashes"]
    assert crashes == round(result.collision_rate * cfg.train.eval_episodes)
    total_reward = (spells["blind_reward_per_step"] * spells["blind_steps"]
                    + spells["clear_reward_per_step"] * spells["clear_steps"])
    assert total_reward == pytest.approx(sum(result.returns))
    assert 0 < spells["blind_mean_speed"] < 50 and 0 < spells["clear_mean_speed"] < 50
    plain = evaluate(policy, envs[:1], config("bagsac"), base_seed=500)
    for env in envs:
        env.close()
    assert plain.spells == {}  # other occlusion modes have no spells
