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
    assert ens.train_step() is None  # not enough data yet
    ens.observe(seen)
    first = ens.train_step()
    for _ in range(300):
        last = ens.train_step()
    assert last < 0.5 * first
    u_seen = ens.disagreement(seen).mean()
    u_novel = ens.disagreement(transitions(500, rng, scale=4.0)).mean()
    assert u_novel > 3 * u_seen  # disagreement is high off the data: an epistemic signal
