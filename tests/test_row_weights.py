"""experiments.row_weights: a replay row's spell told from its observation, and lambda_i split
by spell from a run's checkpoints."""

import json

import numpy as np
import pytest
import torch

from common.algo import losses
from common.algo.ensemble import forward_models
from common.algo.guidance import eq5
from common.config import preset
from common.env.pomdp import PomdpEnv
from common.run import checkpoint
from experiments.row_weights import main, row_weights, spell_posterior


def blackout_config():
    cfg = preset("bagsac-row", level="blackout").validate()
    cfg.env.highway_config = {"duration": 40}
    return cfg


def test_a_rows_spell_is_told_from_its_observation_and_the_state_beside_it():
    """On the env's own steps (real highway-env, the blackout POMDP, random actions), the
    posterior's call matches the env's spell flag on nearly every step, blind and clear, and
    it misreads about as many as it expects to."""
    cfg = blackout_config()
    env = PomdpEnv(cfg.env, cfg.pomdp, seed=5)
    rng = np.random.default_rng(0)
    histories, states, truth = [], [], []
    env.reset()
    for _ in range(1500):
        step = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        histories.append(step.history), states.append(step.state), truth.append(step.blind)
        if step.terminated or step.truncated:
            env.reset()
    env.close()
    truth = np.array(truth)
    posterior = spell_posterior(np.array(histories), np.array(states), cfg)
    called = posterior > 0.5
    assert 0.1 < truth.mean() < 0.35  # both spells well represented
    assert (called[truth]).mean() > 0.95 and (~called[~truth]).mean() > 0.98
    assert (called != truth).mean() == pytest.approx(np.minimum(posterior, 1 - posterior).mean(),
                                                      abs=0.004)


def fake_run(tmp_path, cfg, history, action, state, size, calibration):
    """A run directory with a config and the two checkpoints row_weights reads."""
    run = tmp_path / cfg.run_id
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(cfg.to_dict()))
    data = {"history": history, "action": action, "state": state}
    checkpoint.save(run / "checkpoints" / "learner-0.pt",
                    {"replay": {"size": size, "data": data}, "calibration": calibration})
    checkpoint.save(run / "checkpoints" / "ensemble-0.pt",
                    {"ensemble": {"model": forward_models(cfg, 3).state_dict()}, "env_step": 1234})
    return run


def test_lambda_i_of_each_replay_row_is_split_by_its_spell(tmp_path, capsys):
    """Rows 0-3 blind (every other vehicle hidden, the ego row noisy), rows 4-7 clear (all
    shown, no noise), rows 8-9 past the replay's size (never read); lambda_i is Eq. 5 of each
    row's u under the checkpoint's models."""
    cfg = blackout_config()
    cfg.run_id = "bagsac-row-blackout-s42"
    rows, features, k = cfg.env.observed_vehicles, 5, cfg.pomdp.history_length
    rng = np.random.default_rng(1)
    state = np.zeros((10, rows, features), np.float32)
    state[:, :, 0] = 1.0
    state[:, :, 1:] = rng.uniform(-0.5, 0.5, (10, rows, features - 1))
    newest = state.copy()
    newest[:4, 1:] = 0.0  # blind: every other vehicle hidden
    newest[:4, 0, 1:] += rng.normal(0, 0.1, (4, features - 1))
    history = np.concatenate([rng.normal(0, 1, (10, (k - 1) * rows * features)),
                              newest.reshape(10, -1)], axis=1).astype(np.float32)
    action = rng.uniform(-1, 1, (10, 2)).astype(np.float32)
    with torch.no_grad():  # the models fake_run stores
        x = torch.from_numpy(np.concatenate([history, action], axis=1))
        u = losses.disagreement(forward_models(cfg, 3)(x)).numpy()
    calibration = {"u_lo": float(np.min(u[:8])), "u_hi": float(np.max(u[:8]))}
    run = fake_run(tmp_path, cfg, history, action, state.reshape(10, -1), 8, calibration)
    lam = eq5(u, calibration["u_lo"], calibration["u_hi"], cfg.guidance)
    got = row_weights(run)
    assert (got.rows, got.env_step, got.blind_share) == (8, 1234, 0.5) and got.misread < 1e-6
    assert got.lambda_blind == pytest.approx(lam[:4].mean(), rel=1e-5)
    assert got.lambda_clear == pytest.approx(lam[4:8].mean(), rel=1e-5)
    assert got.lambda_std == pytest.approx(lam[:8].std(), rel=1e-5)
    assert got.u_blind == pytest.approx(np.median(u[:4]), rel=1e-5)
    assert got.at_max_blind + got.at_max_clear == pytest.approx(0.25)  # u_hi's row alone
    main([str(run), "--json", str(tmp_path / "w.json")])
    assert "| bagsac-row-blackout-s42 @1234 | 8 (50%, 0.0%) |" in capsys.readouterr().out
    assert json.loads((tmp_path / "w.json").read_text())[0]["rows"] == 8


def test_a_run_without_blind_spells_or_past_its_warmup_is_refused_by_name(tmp_path):
    cfg = preset("bagsac-row", level="severe").validate()
    cfg.run_id = "bagsac-row-severe-s42"
    zeros = np.zeros((1, 75), np.float32)
    run = fake_run(tmp_path, cfg, zeros, np.zeros((1, 2), np.float32), zeros[:, :25], 1, {})
    with pytest.raises(ValueError, match="bagsac-row-severe-s42: needs a blackout run"):
        row_weights(run)
    cfg = blackout_config()
    cfg.run_id = "warm"
    run = fake_run(tmp_path, cfg, zeros, np.zeros((1, 2), np.float32), zeros[:, :25], 1, {})
    with pytest.raises(ValueError, match="warm: its checkpoint is from the warmup"):
        row_weights(run)
