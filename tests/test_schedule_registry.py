"""A lambda schedule is one class plus one preset: everything else asks the registry.

The toy schedule below is the whole diff of adding a schedule. The config check, the message
bounds, the viewer's text and lines and a serial run take it with nothing else changed.
"""

from pathlib import Path

import pytest

from common.algo import guidance
from common.config import ConfigError, GuidanceConfig, presets
from common.run.checks import check_run
from common.telemetry.blueprint import about_text
from common.telemetry.metrics import read_metrics
from services.schemas import value_bounds
from services.serial.trainer import SerialTrainer
from tests.conftest import small_config


@pytest.fixture
def toy(monkeypatch):
    """Register a toy schedule and its preset for one test (the registries are copies)."""
    monkeypatch.setattr(guidance, "SCHEDULES", dict(guidance.SCHEDULES))
    monkeypatch.setattr(presets, "PRESETS", dict(presets.PRESETS))

    # --- the diff of adding a schedule: one class ...
    class StepDown(guidance.Schedule):
        """lambda_max for the first half of the run, lambda_min after."""

        mode, bounded = "step-down", True

        def __init__(self, cfg: GuidanceConfig, total_steps: int):
            self.cfg, self.total = cfg, total_steps

        @classmethod
        def from_config(cls, cfg: GuidanceConfig, total_steps: int) -> "StepDown":
            return cls(cfg, total_steps)

        @classmethod
        def describe(cls, cfg: GuidanceConfig) -> str:
            return f"step down from {cfg.lambda_max} to {cfg.lambda_min} at half the run"

        def __call__(self, env_step: int, u: float | None = None) -> float:
            return self.cfg.lambda_max if env_step < self.total // 2 else self.cfg.lambda_min

    # ... plus one preset
    def _preset_step_down(cfg):
        cfg.guidance.mode = "step-down"

    presets.PRESETS["step-down"] = _preset_step_down
    # --- end of the diff
    return StepDown


def test_a_new_schedule_is_found_by_every_consumer(toy):
    cfg = check_run(presets.preset("step-down", total_steps=1000))
    schedule = guidance.make_schedule(cfg.guidance, cfg.train.total_steps)
    assert isinstance(schedule, toy) and (schedule(0), schedule(600)) == (0.5, 0.01)
    assert value_bounds(cfg).lam == (0.01, 0.5)
    assert "step down from 0.5 to 0.01" in about_text(cfg)


def test_an_unknown_mode_names_the_field_and_the_known_modes(toy):
    cfg = presets.preset("bagsac")
    cfg.guidance.mode = "nope"
    with pytest.raises(ConfigError, match=r"^guidance.mode: must be one of .*'step-down'.*got 'nope'"):
        check_run(cfg)


def test_a_schedule_that_needs_disagreement_needs_the_ensemble(toy):
    cfg = presets.preset("threshold")
    cfg.ensemble.enabled = False
    with pytest.raises(ConfigError, match="^ensemble.enabled: must be true for guidance.mode=threshold"):
        check_run(cfg)


def test_a_serial_run_trains_with_the_new_schedule(toy, tmp_path: Path):
    cfg = small_config("step-down", tmp_path, steps=120, train__eval_episodes=0)
    summary = SerialTrainer(cfg, quiet=True).run()
    assert summary["status"] == "done"
    lambdas = [r["lambda"] for r in read_metrics(Path(summary["run_dir"]) / "metrics.jsonl", "step")]
    assert lambdas[:60] == [0.5] * 60 and lambdas[60:] == [0.01] * 60
