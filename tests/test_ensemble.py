"""The forward-model ensemble: prediction targets, training, and epistemic disagreement."""

import copy

import numpy as np
import pytest
import torch

from common.algo import losses
from common.algo.ensemble import DisagreementEnsemble
from common.config import preset
from common.env.spec import dims


def transitions(n, rng, scale=1.0):
    cfg = preset("bagsac").validate()
    h = (rng.normal(size=(n, dims(cfg).history)) * scale).astype(np.float32)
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
    forward = ens.model.forward_with_inputs
    ens.model.forward_with_inputs = lambda x: inputs.append(x) or forward(x)
    ens.train_step()
    (x,) = inputs
    n, b = cfg.ensemble.num_members, cfg.ensemble.batch_size
    assert x.shape == (n, b, dims(cfg).history + 2)
    batches = [{tuple(row) for row in member.tolist()} for member in x]
    assert all(batches[i] != batches[j] for i in range(n) for j in range(i + 1, n))


def test_written_out_gradient_steps_as_autograd_and_torch_adam_do(rng):
    """train_step's hand-written backward and FusedAdam against loss.backward() and
    torch.optim.Adam(fused=True) on the same minibatches, 10 steps: equal to float32 rounding
    (the bmm's sums run in another order), each member on its own minibatch."""
    cfg = preset("bagsac").validate()
    ens = DisagreementEnsemble(cfg, seed=0)
    ens.observe(transitions(600, rng))
    model = copy.deepcopy(ens.model)
    adam = torch.optim.Adam(model.parameters(), lr=cfg.ensemble.lr, fused=True)
    batches = []
    sample = ens.replay.sample_index
    ens.replay.sample_index = lambda shape: batches.append(sample(shape)) or batches[-1]
    for _ in range(10):
        loss = ens.train_step()
        idx = batches[-1]
        x = torch.from_numpy(ens.replay.data["input"][idx])
        y = torch.from_numpy(ens.replay.data["target"][idx])
        ref_loss = losses.ensemble_loss(model(x), y)
        adam.zero_grad()
        ref_loss.backward()
        adam.step()
        assert loss == pytest.approx(ref_loss.item() / cfg.ensemble.num_members, rel=1e-5)
        for mine, ref in zip(ens.model.parameters(), model.parameters()):
            assert (mine - ref).abs().max().item() < 2e-6
