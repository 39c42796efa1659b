"""Vanilla SAC sees no privileged input: no state in its transitions, replay, actor or critic.

The check: replace the privileged state an env returns with garbage. A method that never reads
it acts and learns exactly as on the clean env; a guided method does not.
"""

import numpy as np
import torch

from common.algo.gsac import GSACLearner, to_tensors
from common.algo.transitions import replay_columns
from common.config import EnvConfig, preset
from common.env.pomdp import PomdpEnv
from common.run.acting import ActingPolicy, EnvLoop


class GarbageStateEnv(PomdpEnv):
    """Returns random numbers as the privileged state s_t (the observations are untouched)."""

    garbage = np.random.default_rng(0)

    def reset(self, seed=None):
        state, history = super().reset(seed)
        return self.garbage.uniform(-1, 1, state.shape).astype(np.float32), history

    def step(self, action):
        out = super().step(action)
        out.state = self.garbage.uniform(-1, 1, out.state.shape).astype(np.float32)
        return out


def rollout_and_update(method, env_cls, steps=80):
    torch.manual_seed(0)
    cfg = preset(method).validate()
    learner = GSACLearner(cfg)
    env = env_cls(EnvConfig(env_id="highway-fast-v0"), cfg.pomdp, seed=0)
    loop = EnvLoop(env, ActingPolicy(learner.policy_modules()), cfg)
    rows = [loop.step()[0] for _ in range(steps)]
    env.close()
    batch = {k: np.stack([np.asarray(r[k], dtype=np.float32) for r in rows]) for k in rows[0]}
    learner.update(to_tensors(batch), lam=0.1)
    params = [p.detach().clone() for p in learner.control.parameters()]
    return cfg, rows, params


def test_vanilla_columns_hold_no_state():
    assert not {"state", "next_state"} & replay_columns(preset("sac").validate()).keys()
    assert {"state", "next_state"} <= replay_columns(preset("gsac").validate()).keys()


def test_vanilla_sac_acts_and_learns_identically_when_the_state_is_garbage():
    cfg, clean_rows, clean_params = rollout_and_update("sac", PomdpEnv)
    _, garbage_rows, garbage_params = rollout_and_update("sac", GarbageStateEnv)
    assert clean_rows[0].keys() == replay_columns(cfg).keys()
    for a, b in zip(clean_rows, garbage_rows):
        assert all(np.array_equal(a[k], b[k]) for k in a)
    assert all(torch.equal(a, b) for a, b in zip(clean_params, garbage_params))


def test_a_guided_method_does_read_the_state():
    """The same swap changes GSAC: the check above can fail."""
    _, clean_rows, clean_params = rollout_and_update("gsac", PomdpEnv)
    _, garbage_rows, garbage_params = rollout_and_update("gsac", GarbageStateEnv)
    assert not np.array_equal(clean_rows[0]["action"], garbage_rows[0]["action"])
    assert not all(torch.equal(a, b) for a, b in zip(clean_params, garbage_params))
