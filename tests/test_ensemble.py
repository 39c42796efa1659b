"""The forward-model ensemble: prediction targets, training, and epistemic disagreement."""

import numpy as np
import pytest

from common.config import preset
from common.ensemble import DisagreementEnsemble


def transitions(n, rng, scale=1.0):
    cfg = preset("bagsac").validate()
    h = (rng.normal(size=(n, cfg.history_dim)) * scale).astype(np.float32)
    a = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
    next_state = rng.normal(size=(n, 25)).astype(np.float32)
    next_history = np.concatenate([h[:, 25:], 0.5 * h[:, -25:] + 0.1 * a[:, :1]], axis=1)
    return {"history": h, "action": a, "next_history": next_history.astype(np.float32),
            "next_state": next_state}


@pytest.mark.parametrize("target", ["obs", "state"])
def test_target_is_the_next_observation_or_the_next_state(target, rng):
    cfg = preset("bagsac").validate()
    cfg.ensemble.target = target
    batch = transitions(4, rng)
    got = DisagreementEnsemble(cfg, seed=0).target(batch)
    want = batch["next_history"][:, -25:] if target == "obs" else batch["next_state"]
    assert np.array_equal(got, want)


def test_training_lowers_error_and_disagreement_is_higher_off_the_data(rng):
    cfg = preset("bagsac").validate()
    ens = DisagreementEnsemble(cfg, seed=0)
    seen = transitions(2000, rng)
    assert ens.train_step() is None  # nothing to train on yet
    ens.observe(seen)
    first = ens.train_step()
    for _ in range(300):
        last = ens.train_step()
    assert last < 0.5 * first
    u_seen = ens.disagreement(seen).mean()
    u_novel = ens.disagreement(transitions(500, rng, scale=4.0)).mean()
    assert u_novel > 3 * u_seen  # disagreement is high off the data: an epistemic signal


def test_training_starts_with_the_first_transition(rng):
    """Algorithm 1 updates f every step: one stored transition is enough for a step."""
    cfg = preset("bagsac").validate()
    ens = DisagreementEnsemble(cfg, seed=0)
    one = transitions(1, rng)
    ens.observe(one)
    before = [p.detach().clone() for p in ens.model.parameters()]
    first = ens.train_step()
    assert first is not None and ens.updates == 1
    assert all(not np.array_equal(b.numpy(), p.detach().numpy())
               for b, p in zip(before, ens.model.parameters()))
    for _ in range(50):
        last = ens.train_step()
    assert last < first  # it fits the one transition it has


def test_each_member_trains_on_its_own_minibatch(rng):
    cfg = preset("bagsac").validate()
    ens = DisagreementEnsemble(cfg, seed=0)
    ens.observe(transitions(1000, rng))
    inputs = []
    ens.model.register_forward_pre_hook(lambda module, args: inputs.append(args[0]))
    ens.train_step()
    (x,) = inputs
    n, b = cfg.ensemble.num_members, cfg.ensemble.batch_size
    assert x.shape == (n, b, cfg.history_dim + 2)
    batches = [{tuple(row) for row in member.tolist()} for member in x]
    assert all(batches[i] != batches[j] for i in range(n) for j in range(i + 1, n))
