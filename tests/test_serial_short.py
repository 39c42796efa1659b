"""Short serial runs (fast): updates_per_step other than 1, the evaluation steps and the
version each scored, that the seed changes the run, and per-row guidance's lambda_i."""

import json
from pathlib import Path

import numpy as np
import pytest

from common.algo.rate import UpdateRatio
from common.telemetry.metrics import read_metrics
from services.serial.trainer import SerialTrainer
from tests.conftest import small_config

STEPS = 100


def short_config(tmp_path: Path, **overrides):
    return small_config("bagsac", tmp_path, steps=STEPS, train__eval_every=50,
                        env__highway_config={"duration": 4}, **overrides)


@pytest.mark.parametrize("ups", [0.5, 2.0])
def test_updates_follow_updates_per_step_and_evals_score_the_policy_of_their_step(ups, tmp_path):
    cfg = short_config(tmp_path, train__updates_per_step=ups)
    summary = SerialTrainer(cfg, quiet=True).run()
    rate = UpdateRatio(ups, cfg.sac.learning_starts)
    assert summary["updates"] == int(ups * (STEPS - 64 + 1)) == rate.target_updates(STEPS)
    metrics = Path(summary["run_dir"]) / "metrics.jsonl"
    steps = list(read_metrics(metrics, "step"))
    assert [r["updates"] for r in steps] == [rate.target_updates(t + 1) for t in range(STEPS)]
    evals = list(read_metrics(metrics, "eval"))
    assert [(e["env_step"], e["policy_version"]) for e in evals] == [
        (k, rate.target_updates(k)) for k in (50, 100)]


def test_another_seed_gives_another_run(tmp_path):
    a = SerialTrainer(short_config(tmp_path / "a"), quiet=True)
    b = SerialTrainer(short_config(tmp_path / "b", train__seed=8), quiet=True)
    assert a.initial_weights != b.initial_weights  # networks
    assert (a.loop.state != b.loop.state).any()  # traffic
    runs = [t.run() for t in (a, b)]
    u = [[r["u"] for r in read_metrics(Path(s["run_dir"]) / "metrics.jsonl", "step")]
         for s in runs]
    assert u[0] != u[1]  # and what the ensemble saw


def test_per_row_guidance_gives_each_sampled_row_eq5_of_its_disagreement_now(tmp_path):
    """Each update's lambda_i are Eq. 5 of the sampled rows' u(h_i, a_i) under the ensemble as
    it is at that update, with the schedule's calibration: lambda_max in the warmup."""
    cfg = small_config("bagsac-row", tmp_path, steps=STEPS, train__eval_every=50,
                       env__highway_config={"duration": 4}, guidance__warmup_steps=80)
    trainer = SerialTrainer(cfg, quiet=True)
    update, seen = trainer.learner.update, []

    def checked_update(batch, lam):
        rows = {k: v.numpy() for k, v in batch.items()}
        u = trainer.ensemble.disagreement(rows)
        calibration = trainer.schedule.calibration()
        seen.append((lam.numpy().copy(), u, calibration))
        return update(batch, lam)

    trainer.learner.update = checked_update
    trainer.run()
    g = cfg.guidance
    warm = [lam for lam, _, calib in seen if not calib]
    calibrated = [(lam, u, calib) for lam, u, calib in seen if calib]
    assert warm and calibrated
    assert all(lam.shape == (cfg.sac.batch_size,) and (lam == np.float32(g.lambda_max)).all()
               for lam in warm)
    for lam, u, calib in calibrated:
        place = np.clip((u - calib["u_lo"]) / (calib["u_hi"] - calib["u_lo"]), 0.0, 1.0)
        np.testing.assert_allclose(lam, g.lambda_min + (g.lambda_max - g.lambda_min) * place,
                                   rtol=1e-6)
    assert len({float(v) for v in calibrated[-1][0]}) > 1  # the rows differ



def test_a_blackout_run_writes_lambda_and_u_around_the_onsets(tmp_path):
    cfg = small_config("bagsac", tmp_path, steps=400, pomdp__level="blackout",
                       pomdp__occlusion_mode="blackout", guidance__warmup_steps=100,
                       env__highway_config={"duration": 20})
    summary = SerialTrainer(cfg, quiet=True).run()
    onsets = json.loads((Path(summary["run_dir"]) / "onsets.json").read_text())
    assert onsets["offsets"] == list(range(-10, 31)) and onsets["onsets"] >= 1
    assert all(0.01 <= v <= 0.5 for v in onsets["lambda"])
