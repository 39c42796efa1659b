"""Faults are loud: a non-finite loss, a stalled run or a silent ensemble end the run as failed,
with the reason, in summary.json and on the console."""

import json
import math
import time

import pytest
import torch

from common.run.faults import RunFailed, Watchdog, check_finite_losses, check_finite_weights
from services.serial.trainer import SerialTrainer
from tests.conftest import small_config


def test_a_non_finite_loss_or_weight_is_named():
    check_finite_losses({"critic_loss": 1.0, "control_loss": -2.0}, updates=3)
    with pytest.raises(RunFailed, match="non-finite control_loss .* at update 3"):
        check_finite_losses({"critic_loss": 1.0, "control_loss": math.nan}, updates=3)
    weights = [("control.body.0.weight", torch.ones(2, 2)), ("guiding.body.0.bias", torch.ones(2))]
    check_finite_weights(weights, updates=7)
    weights[1][1][0] = math.inf
    with pytest.raises(RunFailed, match="guiding.body.0.bias at update 7"):
        check_finite_weights(weights, updates=7)


def test_the_watchdog_fails_a_stalled_run_and_a_silent_ensemble():
    dog = Watchdog(stall_s=0.2, lambda_s=0.1, expects_lambda=True)
    dog.moved(10, 5)
    dog.lambda_arrived()
    dog.check(training=True, waiting_for="")
    time.sleep(0.15)
    with pytest.raises(RunFailed, match="no lambda from the ensemble"):
        dog.check(training=True, waiting_for="")
    dog.lambda_arrived()
    dog.moved(11, 6)
    dog.check(training=True, waiting_for="")  # both fresh again
    time.sleep(0.25)
    dog.lambda_arrived()
    with pytest.raises(RunFailed, match="no progress for .* at env step 11, update 6 .* \\| waiting"):
        dog.check(training=True, waiting_for=" | waiting for x")
    dog.check(training=False, waiting_for="")  # after training, the final eval has its own timeout


def test_the_lambda_clock_starts_at_the_first_env_step_at_the_latest():
    dog = Watchdog(stall_s=10.0, lambda_s=0.1, expects_lambda=True)
    time.sleep(0.15)  # a slow start (the services still loading): nothing to score yet
    dog.moved(1, 0)
    dog.check(training=True, waiting_for="")
    time.sleep(0.15)
    with pytest.raises(RunFailed, match="no lambda from the ensemble"):
        dog.check(training=True, waiting_for="")


def test_a_method_without_an_ensemble_does_not_wait_for_lambda():
    dog = Watchdog(stall_s=10.0, lambda_s=0.01, expects_lambda=False)
    dog.moved(100, 50)
    time.sleep(0.05)
    dog.check(training=True, waiting_for="")


def test_a_serial_run_with_a_non_finite_loss_ends_failed(tmp_path, monkeypatch):
    cfg = small_config("bagsac", tmp_path, steps=200)
    trainer = SerialTrainer(cfg, quiet=True)
    real = trainer.learner.update

    def blows_up_at_update_10(batch, lam):
        metrics = real(batch, lam)
        return {**metrics, "critic_loss": math.nan} if trainer.learner.updates == 10 else metrics
    monkeypatch.setattr(trainer.learner, "update", blows_up_at_update_10)
    summary = trainer.run()
    assert summary["status"] == "failed"
    assert summary["reason"] == "non-finite critic_loss (nan) at update 10"
    assert summary["env_steps"] == 72  # update 10 is due at step 73, which is not counted
    on_disk = json.loads((tmp_path / cfg.run_id / "summary.json").read_text())
    assert on_disk["status"] == "failed" and on_disk["reason"] == summary["reason"]


def test_a_finished_serial_run_says_done(tmp_path):
    summary = SerialTrainer(small_config("sac", tmp_path, steps=80), quiet=True).run()
    assert summary["status"] == "done" and summary["reason"] is None
