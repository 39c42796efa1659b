"""The paper's warmup as options: an ensemble untrained for W steps (ensemble.train_start) and
every guided method at lambda_max through them (guidance.shared_warmup), so one seed's warmup
transitions are the same for fixed, gsac, linear and bagsac; and the warmup grids."""

from pathlib import Path

import numpy as np
import pytest

from common.algo.ensemble import DisagreementEnsemble
from common.algo.guidance import make_schedule
from common.config import ConfigError, preset
from common.telemetry.metrics import read_metrics
from experiments.grids import PAPER_WARMUP, WARMUP_CELLS, grid
from services.serial.trainer import SerialTrainer
from tests.conftest import small_config
from tests.test_ensemble import transitions

GUIDED = ("fixed", "gsac", "linear", "bagsac")


def warmup_rows(method: str, tmp_path, shared: bool) -> tuple[np.ndarray, list[float]]:
    """The replay rows and lambda_t of a run that stops at the end of its warmup."""
    cfg = small_config(method, tmp_path, steps=120, guidance__warmup_steps=120,
                       guidance__shared_warmup=shared, ensemble__train_start=120)
    cfg.train.eval_episodes = 0
    trainer = SerialTrainer(cfg, quiet=True)
    summary = trainer.run()
    assert summary["updates"] == 120 - cfg.sac.learning_starts + 1  # updates ran in the warmup
    lambdas = [r["lambda"] for r in read_metrics(Path(summary["run_dir"]) / "metrics.jsonl", "step")]
    return trainer.replay.rows[:trainer.replay.size].copy(), lambdas


def test_a_shared_warmup_gives_every_guided_method_the_same_transitions(tmp_path):
    rows = {m: warmup_rows(m, tmp_path / m, shared=True) for m in GUIDED}
    first, lambdas = rows["fixed"]
    assert set(lambdas) == {0.5}
    for method in GUIDED[1:]:
        assert np.array_equal(rows[method][0], first), method
        assert set(rows[method][1]) == {0.5}, method
    # without it fixed lambda = 0.01 updates otherwise from the first update on
    assert not np.array_equal(warmup_rows("fixed", tmp_path / "own", shared=False)[0], first)


def test_fixed_and_linear_hold_lambda_max_through_a_shared_warmup_only():
    for method, after in (("fixed", 0.01), ("gsac", 0.1)):
        cfg = preset(method)
        assert make_schedule(cfg.guidance, 1000)(0) == after
        cfg.guidance.shared_warmup = True
        schedule = make_schedule(cfg.guidance, 1000)
        assert schedule(0) == schedule(799) == 0.5 and schedule(800) == after
    cfg = preset("linear")
    cfg.guidance.shared_warmup = True
    linear = make_schedule(cfg.guidance, 1000)
    assert linear(799) == 0.5 and linear(800) == pytest.approx(0.5 - 0.49 * 0.8)


def test_the_ensemble_waits_train_start_transitions_before_its_first_update(rng):
    cfg = preset("bagsac")
    cfg.ensemble.train_start = 3
    ens = DisagreementEnsemble(cfg.validate(), seed=0)
    before = [p.detach().clone() for p in ens.model.parameters()]
    for _ in range(3):
        ens.observe(transitions(1, rng))
        assert ens.train_step() is None
    assert all(np.array_equal(b, p.detach()) for b, p in zip(before, ens.model.parameters()))
    ens.observe(transitions(1, rng))
    assert ens.train_step() is not None and ens.updates == 1 and ens.steps == 4
    restored = DisagreementEnsemble(cfg, seed=0)
    restored.load_state_dict(ens.state_dict())
    assert restored.steps == 4
    old = {k: v for k, v in ens.state_dict().items() if k != "steps"}  # an older checkpoint
    restored.load_state_dict(old)
    assert restored.steps == ens.updates


def test_train_start_is_validated():
    cfg = preset("bagsac")
    cfg.ensemble.train_start = -1
    with pytest.raises(ConfigError, match="^ensemble.train_start: must be an integer >= 0"):
        cfg.validate()


def test_the_warmup_grids_vary_only_the_warmup():
    factorial = grid("warmup-factorial")
    assert len(factorial) == 2 * len(WARMUP_CELLS)
    assert {s.overrides for s in factorial} == set(WARMUP_CELLS.values())
    assert {(s.method, s.seed, s.steps, s.env_id) for s in factorial} == {
        ("bagsac", 42, 10_000, "highway-v0")}
    warm = grid("paper-warmup")
    assert len(warm) == 7 * 3 * 3
    assert {s.overrides for s in warm if s.method == "sac"} == {()}  # no warmup of its own
    by_method = {s.method: dict(s.overrides) for s in warm}
    assert by_method["fixed"] == {"guidance.shared_warmup": True}  # no ensemble to hold back
    assert by_method["bagsac"] == {"ensemble.train_start": 800}  # its warmup is lambda_max already
    assert by_method["gsac"] == dict(PAPER_WARMUP)
    for spec in warm:
        cfg = spec.config("runs")
        assert cfg.guidance.warmup_steps == 800 and cfg.sac.learning_starts == 256


def test_a_grid_slice_runs_serially_or_again_under_run_ids_of_its_own(tmp_path, capsys):
    from experiments.sweep import main as sweep_main

    def listed(*args: str) -> list[str]:
        assert sweep_main(["synchronous", "--list", "--runs-dir", str(tmp_path),
                           "--results", str(tmp_path), *args]) == 0
        return [line.split()[1] for line in capsys.readouterr().out.splitlines()]

    assert listed("--match", "bagsac-severe-*", "--mode", "serial") == [
        f"bagsac-severe-highway-s{s}-50k-serial" for s in (42, 123, 7)]
    assert listed("--match", "fixed-moderate-*-s7-*", "--match", "sac-severe-highway-s42-*",
                  "--mode", "cluster", "--repeat", "b") == [
        "sac-severe-highway-s42-50k-repb", "fixed-moderate-highway-s7-50k-repb"]
    with pytest.raises(SystemExit):
        listed("--repeat", "not-alnum")


def test_the_headline_grid_goes_seed_by_seed_and_shares_the_paper_warmup_runs():
    headline = grid("headline")
    assert len(headline) == 10 * (7 + 4) and len(set(headline)) == len(headline)
    assert [s.seed for s in headline[:11]] == [42] * 11 and headline[11].seed == 123
    cells = {(s.method, s.level) for s in headline}
    assert {s.run_id for s in grid("paper-warmup") if (s.method, s.level) in cells} < {
        s.run_id for s in headline}  # its seeds 42, 123, 7 are the paper-warmup grid's
    # sac has no warmup to change: its headline runs are the synchronous grid's
    assert {s for s in headline if s.method == "sac" and s.seed in (42, 123, 7)} == {
        s for s in grid("synchronous") if s.method == "sac"}
