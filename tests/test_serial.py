"""The serial trainer end to end on real highway-env: files, rerun read-back, Eq. 5, seeds."""

import json
from pathlib import Path

import numpy as np
import pytest

from common.telemetry.metrics import read_metrics
from services.serial.trainer import SerialTrainer
from tests.conftest import read_rrd_scalars, small_config

pytestmark = pytest.mark.slow  # about 2,300 env steps of training


def run(cfg):
    return SerialTrainer(cfg, quiet=True).run()


@pytest.fixture(scope="module")
def bagsac_run(tmp_path_factory):
    cfg = small_config("bagsac", tmp_path_factory.mktemp("runs"), steps=400)
    return cfg, run(cfg)


def test_bagsac_writes_config_metrics_and_rrd(bagsac_run):
    cfg, summary = bagsac_run
    run_dir = Path(summary["run_dir"])
    saved = json.loads((run_dir / "config.json").read_text())
    assert saved["method"] == "bagsac" and saved["guidance"]["warmup_steps"] == 150
    steps = list(read_metrics(run_dir / "metrics.jsonl", "step"))
    assert [r["env_step"] for r in steps] == list(range(400))
    assert summary["updates"] == 400 - cfg.sac.learning_starts + 1
    evals = list(read_metrics(run_dir / "metrics.jsonl", "eval"))
    assert [e["env_step"] for e in evals] == [200, 400]
    assert {"mean_return", "collision_rate", "mean_speed", "mean_abs_jerk"} <= evals[0].keys()
    assert list(read_metrics(run_dir / "metrics.jsonl", "episode"))
    assert {"critic_loss", "alpha_control", "ensemble_loss"} <= steps[-1].keys()

    series = read_rrd_scalars(run_dir / "serial.rrd")
    lam_steps, lam = series["/guidance/lambda"]
    assert lam_steps.tolist() == list(range(400))
    assert np.allclose(lam, [r["lambda"] for r in steps])
    u_steps, log_u = series["/disagreement/log10_u"]
    assert np.allclose(10 ** log_u, [r["u"] for r in steps], rtol=1e-5)
    assert "/returns/episode" in series and "/returns/eval" in series
    assert "/loss/critic_loss" in series and "/alpha/control" in series


def test_lambda_is_lambda_max_in_warmup_then_follows_eq5(bagsac_run):
    cfg, summary = bagsac_run
    g = cfg.guidance
    steps = list(read_metrics(Path(summary["run_dir"]) / "metrics.jsonl", "step"))
    warm = steps[:g.warmup_steps]
    assert all(r["lambda"] == g.lambda_max for r in warm)
    u_warm = np.array([r["u"] for r in warm])
    u_lo, u_hi = np.percentile(u_warm, 10), np.percentile(u_warm, 90)
    after = steps[g.warmup_steps:]
    assert all(r["u_lo"] == pytest.approx(u_lo) and r["u_hi"] == pytest.approx(u_hi) for r in after)
    for r in after:
        expected = g.lambda_min + (g.lambda_max - g.lambda_min) * np.clip(
            (r["u"] - u_lo) / (u_hi - u_lo), 0, 1)
        assert r["lambda"] == pytest.approx(expected)
    assert len({round(r["lambda"], 6) for r in after}) > 10  # lambda moves after warmup


def records(tmp_path: Path, **overrides) -> list[dict]:
    """A 300-step bagsac run's metrics records, less wall-clock fields."""
    cfg = small_config("bagsac", tmp_path, steps=300, **overrides)
    out = run(cfg)
    return [{k: v for k, v in r.items() if k != "wall"}
            for r in read_metrics(Path(out["run_dir"]) / "metrics.jsonl")
            if r["kind"] != "summary"]


def test_two_runs_with_one_seed_are_identical(tmp_path):
    assert records(tmp_path / "a") == records(tmp_path / "b")


def test_stock_highway_env_trains_exactly_like_the_accelerated_one(tmp_path):
    assert records(tmp_path / "a", env__accelerated=False) == records(tmp_path / "b")


@pytest.mark.parametrize("method", ["sac", "gsac", "fixed", "linear", "threshold", "bagsac-state",
                                    "bagsac-row", "gru-sac"])
def test_every_method_trains(method, tmp_path):
    cfg = small_config(method, tmp_path, steps=220)
    summary = run(cfg)
    assert summary["updates"] == 220 - cfg.sac.learning_starts + 1
    steps = list(read_metrics(Path(summary["run_dir"]) / "metrics.jsonl", "step"))
    lam = [r["lambda"] for r in steps]
    if method == "sac":
        assert set(lam) == {0.0} and all(r["u"] is None for r in steps)
    elif method == "linear":
        assert lam[0] == pytest.approx(0.5) and lam == sorted(lam, reverse=True)
    elif method in ("gsac", "fixed"):
        assert set(lam) == {cfg.guidance.lambda_fixed}
    elif method == "threshold":
        assert set(lam[cfg.guidance.warmup_steps:]) <= {cfg.guidance.lambda_min,
                                                        cfg.guidance.lambda_max}
    if method in ("gsac", "threshold", "bagsac-state"):
        assert all(r["u"] > 0 for r in steps)
    assert all(np.isfinite(r["critic_loss"]) for r in steps if "critic_loss" in r)
