"""Grids, the report's arithmetic on synthetic run files, and a real interrupted sweep."""

import json
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from common.config import preset, set_field
from experiments.grids import GRIDS, grid
from experiments.report import report
from experiments.runs import load_runs
from experiments.sweep import Running, stop


def test_grids_hold_the_paper_protocol():
    main = grid("main")
    assert len(main) == 7 * 3 * 3 and len({s.run_id for s in main}) == len(main)
    assert {s.seed for s in main} == {42, 123, 7} and {s.steps for s in main} == {50_000}
    assert {s.env_id for s in main} == {"highway-v0"}
    levels = [s.level for s in main]  # each level's table completes before the next starts
    assert levels == sorted(levels, key=("mild", "moderate", "severe").index)
    cfg = main[0].config("runs")
    assert (cfg.train.eval_every, cfg.train.eval_episodes) == (1500, 5)
    for name in GRIDS:
        for spec in grid(name):
            spec.config("runs")  # every spec validates
    warmup = [s.run_id for s in grid("ablation-warmup")]
    assert warmup[0] == "bagsac-severe-highway-s42-50k"  # W=800 is the default run, shared
    assert set(grid("ablation-ensemble")) & set(grid("main"))  # the N=5 cell is a main run
    assert {dict(s.overrides).get("ensemble.num_members", 5) for s in grid("ablation-ensemble")} \
        == {1, 3, 5, 7}
    assert {dict(s.overrides).get("guidance.lambda_max", 0.5)
            for s in grid("ablation-lambda-max")} == {0.1, 0.25, 0.5, 1.0}
    markov = [s for s in grid("ablation-occlusion") if s.overrides]
    assert markov and all(dict(s.overrides)["pomdp.occlusion_mode"] == "markov" for s in markov)
    claims = grid("claims")  # 7 methods and sac K=3 x (blackout, severe) x 3 seeds
    assert len(claims) == 48 and {s.level for s in claims} == {"blackout", "severe"}
    assert len(set(claims) - set(main)) == 24 + 3 * 3  # severe shares main's 5 methods' runs
    blackout = [s for s in claims if s.level == "blackout"]
    assert claims[:24] == blackout and blackout[0].method != "sac"  # blackout first, guided first
    assert [(s.method, dict(s.overrides).get("pomdp.history_length", 1)) for s in blackout[-9:]] \
        == [("sac", 1)] * 3 + [("sac", 3)] * 3 + [("gru-sac", 1)] * 3  # the slowest last


def test_a_grid_runs_with_the_update_asked_for():
    """--update: every run's config has it, and a non-default update gets run ids of its own
    (a manual-update result is never taken for a compiled one); the default changes nothing."""
    default, compiled = grid("main"), grid("main", "compiled")
    assert grid("main", "manual") == default
    assert all(s.config("runs").sac.update == "compiled" for s in compiled)
    assert {s.run_id for s in compiled}.isdisjoint(s.run_id for s in default)
    assert compiled[0].run_id == default[0].run_id + "-upd-compiled"
    assert "--set" in compiled[0].cli_args() and "sac.update=compiled" in compiled[0].cli_args()
    gru = [s for s in grid("claims", "compiled") if s.method == "gru-sac"]  # autograd only
    assert gru and all(s.config("runs").sac.update == "autograd" and not s.overrides for s in gru)


def write_run(root: Path, method: str, level: str, seed: int, returns, collisions=None,
              lambdas=None, steps=15_000, finished=True, overrides=(), train_seconds=None,
              log_every=None, status=None, us=None, calibration=(0.05, 0.5), spells=None,
              onsets=None, ensemble_cpu=None, row_lambdas=None) -> Path:
    """A synthetic run directory: serial, or cluster-style (a step record every `log_every`
    env steps, no serial.rrd) when `log_every` is given; `us` are the steps' u_t, `row_lambdas`
    their per-row guidance's mean lambda_i; `spells` every eval's, `onsets` the run's
    onsets.json."""
    cfg = preset(method, level, "highway-v0", seed, steps)
    for dotted, value in overrides:
        set_field(cfg, dotted, value)
    cfg.run_id = f"{method}-{level}-s{seed}" + "".join(f"-{v}" for _, v in overrides)
    if log_every:
        cfg.train.log_every = log_every
    run_dir = root / cfg.run_id
    run_dir.mkdir(parents=True)
    (run_dir / "config.json").write_text(json.dumps(cfg.to_dict()))
    (run_dir / ("learner-0.rrd" if log_every else "serial.rrd")).write_bytes(b"")
    lines = []
    for i, lam in enumerate(lambdas or []):
        step = (i + 1) * log_every if log_every else i
        lines.append({"kind": "step", "env_step": step, "wall": 0, "lambda": lam,
                      "u": 0.1 + i if us is None else us[i], "u_lo": calibration[0],
                      "u_hi": calibration[1],
                      **({"lambda_rows_mean": row_lambdas[i]} if row_lambdas else {})})
    for i, ret in enumerate(returns):
        lines.append({"kind": "eval", "env_step": 1500 * (i + 1), "wall": 0, "mean_return": ret,
                      "collision_rate": (collisions or [0.0] * len(returns))[i],
                      "mean_speed": 25.0, "mean_abs_jerk": 1.0, "returns": [ret] * 5,
                      **({"spells": spells} if spells else {})})
    if onsets:
        (run_dir / "onsets.json").write_text(json.dumps(onsets))
    if finished:
        summary = {"run_id": cfg.run_id, "train_seconds": train_seconds,
                   **({"status": status} if status else {}),
                   **({"cpu": {"processes": {"ensemble-0": {"cpu_s": ensemble_cpu}}}}
                      if ensemble_cpu else {})}
        lines.append({"kind": "summary", "env_step": steps, "wall": 0, **summary})
        (run_dir / "summary.json").write_text(json.dumps(summary))
    (run_dir / "metrics.jsonl").write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    return run_dir


def test_report_tables_match_hand_computed_values(tmp_path):
    # last-5 of each seed: 100, 120, 80 -> mean 100, population std 16.33, CV 16.3 %, min 80
    write_run(tmp_path, "fixed", "severe", 42, [0, 0, 100, 100, 100, 100, 100])
    write_run(tmp_path, "fixed", "severe", 123, [120] * 5, collisions=[0.2] * 5)
    write_run(tmp_path, "fixed", "severe", 7, [50, 80, 80, 80, 80, 80])
    write_run(tmp_path, "bagsac", "mild", 42, [10, 20, 30, 40, 50],
              lambdas=[0.5] * 800 + [0.01] * 150 + [0.3] * 50)
    text = report(tmp_path, tmp_path / "out", plots=False)
    assert "100.0 ± 16.3 (3 seeds)" in text
    assert "| fixed | ours | 100.0 | 120.0 | 80.0 | 100.0 | 16.3 | 80.0 |" in text  # multi-seed
    assert "30.0 ± 14.1 (1 seed)" in text  # one seed: std over its last 5 evals
    assert "| fixed | ours | n/a | n/a | 6.7% |" in text  # collision: (0 + 20 + 0) / 3
    assert "| bagsac | mild | preset | s42 | 850 (85.0%) | exact |" in text  # lambda > 0.02 on 800 + 50
    assert "| sac | ours | n/a | n/a | n/a |" in text
    csvs = sorted((tmp_path / "out").glob("*/*.csv"))
    assert csvs and "fixed" in csvs[0].read_text()
    assert len(load_runs(tmp_path)) == 4


def test_blind_spells_get_their_table_and_the_onsets_their_plot(tmp_path):
    def spells(blind_steps, blind, clear_steps, clear):  # (reward per step, speed, crashes)
        return {"blind_steps": blind_steps, "clear_steps": clear_steps,
                **{f"{kind}_{field}": value for kind, values in (("blind", blind), ("clear", clear))
                   for field, value in zip(("reward_per_step", "mean_speed", "crashes"), values)}}
    def onsets(lam, log10_u, n):
        return {"offsets": [-1, 0, 1], "lambda": lam, "log10_u": log10_u, "onsets": n}
    for seed, spell, onset in (
            (42, spells(100, (0.4, 20.0, 1), 300, (0.8, 25.0, 0)),
             onsets([0.1, 0.3, 0.4], [-2.0, -1.0, -1.5], 12)),
            (123, spells(300, (0.8, 24.0, 2), 100, (0.4, 21.0, 1)),
             onsets([0.3, 0.5, 0.2], [-1.0, -1.0, -0.5], 8))):
        write_run(tmp_path, "bagsac", "blackout", seed, [50.0] * 5, spells=spell, onsets=onset)
    write_run(tmp_path, "gru-sac", "severe", 42, [70.0] * 5)
    write_run(tmp_path, "sac", "severe", 3, [90.0] * 5)  # a seed beyond the claims grid's
    for seed, score, crashed in ((42, 40.0, 0.2), (123, 60.0, 0.4)):
        write_run(tmp_path, "sac", "severe", seed, [score] * 5, collisions=[crashed] * 5,
                  overrides=(("pomdp.history_length", 3),))
    text = report(tmp_path, tmp_path / "o")
    memory = text.split("### Memory without a teacher")[1].split("###")[0]
    assert "| sac, K=3 window | severe | 40.0 | 60.0 | n/a | 50.0 | [40.0, 60.0] range, n=2 | 30.0% | 25.0 |" in memory
    assert "| gru-sac, GRU state | severe | 70.0 | n/a | n/a | 70.0 | n/a | 0.0% | 25.0 |" in memory
    assert "sac, o_t only" not in memory  # its one run is seed 3's, not one of the grid's
    severe = text.split("### Intervals: the claims grid (severe, seeds 42, 123, 7)")[1].split("###")[0]
    assert "| sac K=3 | 2 | 50.0 |" in severe and "| gru-sac | 1 | 70.0 |" in severe
    assert "| sac | " not in severe  # its one run is seed 3's
    # pooled step by step over both seeds' last 5 evaluations: 2,000 blind and 2,000 clear steps
    assert "| bagsac | 0.700 | 0.700 | 23.0 | 24.0 | 7.5 (15) | 2.5 (5) | 50% |" in text
    # each seed's before/onset means (and u_t ratios 10^0.75, 10^0.25), then over seeds; the
    # peaks from the seeds' mean profile: lambda [0.2, 0.4, 0.3], log10 u [-1.5, -1, -1]
    assert "| bagsac | 2 | 20 | 0.2 | 0.35 | 0.4 at +0 | 3.70x (1.78-5.62) | 3.16x at +0 |" in text
    assert "Intervals (blackout" in text and "| gru-sac | 1 | 70.0 |" in text  # a claims method
    activity = text.split("### Steps with lambda_t")[1].split("###")[0]
    assert "| bagsac | blackout |" in activity and "gru-sac" not in activity  # no lambda_t
    blackout_seeds = text.split("### Multi-seed, blackout")[1].split("###")[0]
    assert "| bagsac | ours | 50.0 | 50.0 | 50.0 |" in blackout_seeds and "| sac |" not in blackout_seeds
    assert "![onsets]" in text and "Runs (2): bagsac-blackout-s123, bagsac-blackout-s42" in text
    assert (tmp_path / "o" / "highway-v0-15000-ev1500x5-serial" / "onsets.png").stat().st_size > 0


def test_ensemble_ablation_rows_with_params_and_relative_time(tmp_path):
    for n, seconds, cpu in ((1, 100.0, 20.0), (5, 125.0, 50.0)):
        write_run(tmp_path, "bagsac", "moderate", 42, [float(n)] * 5,
                  overrides=(("ensemble.num_members", n),) if n != 5 else (),
                  train_seconds=seconds, ensemble_cpu=cpu)
    text = report(tmp_path, tmp_path / "o", plots=False)
    # 5 members of 77 -> 64 -> 64 -> 25: 10,777 parameters each
    assert "| 5 (default) | ours | 5.0 | 0.0 | 1 | +54K | 125 s (1.25x N=1) | 50 s (2.50x N=1) |" in text
    assert "| 1 | ours | 1.0 | 0.0 | 1 | +11K | 100 s (1.00x N=1) | 20 s (1.00x N=1) |" in text
    assert "| 7 | ours | n/a | n/a | n/a | n/a | n/a | n/a |" in text
    assert "| 5 (default) | paper | 126.6 | n/a | n/a | +82K | 1.25x N=1 | n/a |" in text
    assert "| 5 (default) | Δ | -121.6 | n/a | n/a | n/a | n/a | n/a |" in text


def test_ablation_rows_stand_on_the_ablation_seeds_with_intervals(tmp_path):
    # after the warmup (800 steps at 0.5), 100 steps at 0.01 and 100 at 0.21: a mean of 0.11
    lambdas = [0.5] * 801 + [0.01] * 100 + [0.21] * 100
    for seed, score in ((42, 100.0), (123, 120.0), (7, 80.0), (3, 500.0)):  # seed 3: not an ablation seed
        write_run(tmp_path, "bagsac", "severe", seed, [score] * 5, lambdas=lambdas)
    for seed, score in ((42, 50.0), (123, 70.0)):
        write_run(tmp_path, "bagsac", "severe", seed, [score] * 5,
                  overrides=(("guidance.warmup_steps", 2000),))
    text = report(tmp_path, tmp_path / "o", plots=False)
    assert "| 800 (default) | ours | 100.0 | 16.3 | 3 | 120.0 | 901 (90.0%) | 0.110 |" in text
    assert "| 2000 | ours | 60.0 | 10.0 | 2 | 70.0 | n/a | n/a |" in text
    assert "| 800 (default) | 3 | 100.0 | 16.3% | 80.0 | [80.0, 120.0] range, n=3 | 100.0 |" in text
    assert "| 2000 | 2 | 60.0 | 16.7% | 50.0 | [50.0, 70.0] range, n=2 | 60.0 |" in text
    assert "Intervals separate: 800 (default) > 2000." in text
    assert "| bagsac | 4 | 200.0 |" in text  # the severe table keeps every seed


def test_an_ablations_runs_get_a_row_each_with_their_guidance_after_the_warmup(tmp_path):
    # after the warmup (801 steps), 200 steps: 40 at lambda_max 0.5, 100 at 0.01, 60 at 0.25
    # -> active 100/200, at lambda_max 40/200, mean (20 + 1 + 15) / 200 = 0.18;
    # u_t after it: 150 at 0.05 and 50 at 0.25 -> median 0.05 (its mean would be 0.1)
    write_run(tmp_path, "bagsac", "severe", 42, [90.0, 100.0, 110.0, 100.0, 100.0],
              collisions=[0.0, 0.0, 0.2, 0.4, 0.0],
              lambdas=[0.5] * 801 + [0.5] * 40 + [0.01] * 100 + [0.25] * 60,
              us=[0.2] * 801 + [0.05] * 150 + [0.25] * 50, calibration=(0.03, 0.3))
    write_run(tmp_path, "bagsac", "severe", 7, [60.0] * 5, overrides=(("guidance.lambda_max", 1.0),))
    write_run(tmp_path, "linear", "severe", 123, [70.0] * 5,
              overrides=(("pomdp.mean_burst_length", 5.0), ("pomdp.occlusion_mode", "markov")))
    text = report(tmp_path, tmp_path / "o", plots=False)
    assert "### Per seed: lambda_max (bagsac, severe)" in text
    assert ("| 0.5 (default) | s42 | 100.0 | 6.3 | 12.0% | 110.0 | 50.0% | 20.0% | 0.180 | 0.05 "
            "| 0.03 | 0.3 |") in text
    assert "| 1.0 | s7 | 60.0 | 0.0 | 0.0% | 60.0 | n/a | n/a | n/a | n/a | n/a | n/a |" in text
    assert "| linear (markov) | s123 | 70.0 | 0.0 | 0.0% | 70.0 | n/a |" in text  # the occlusion's


def test_a_repeated_seed_counts_once_newest_first(tmp_path):
    write_run(tmp_path / "a", "gsac", "mild", 42, [10.0] * 5)
    time.sleep(0.05)
    write_run(tmp_path / "b", "gsac", "mild", 42, [30.0] * 5)
    for d in (tmp_path / "a").iterdir():
        d.rename(tmp_path / f"old-{d.name}")
    for d in (tmp_path / "b").iterdir():
        d.rename(tmp_path / d.name)
    text = report(tmp_path, tmp_path / "o", plots=False)
    assert "| gsac | ours | 30.0 ± 0.0 (1 seed)" in text and "left out: old-gsac-mild-s42" in text


def test_unfinished_runs_are_left_out_unless_asked(tmp_path):
    write_run(tmp_path, "linear", "mild", 42, [10.0] * 5, finished=False)
    assert load_runs(tmp_path) == []
    assert "| linear | ours | 10.0 ± 0.0 (1 seed)" in report(tmp_path, tmp_path / "o", plots=False,
                                                       partial=True)


def test_stopping_a_sweep_kills_a_run_that_outlives_sigterm():
    spec = grid("smoke")[0]
    stubborn = "import signal, sys, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); " \
               "print(flush=True); time.sleep(60)"
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
             for code in (stubborn, "import time; print(flush=True); time.sleep(60)")]
    for p in procs:  # both are up, the stubborn one ignoring SIGTERM
        p.stdout.readline()
    running = [Running(spec, p, slot, 0.0) for slot, p in enumerate(procs)]
    started = time.monotonic()
    assert stop(running, timeout_s=1.0) == [spec.run_id]  # only the stubborn one was killed
    assert time.monotonic() - started < 10
    assert procs[0].returncode == -signal.SIGKILL and procs[1].returncode == -signal.SIGTERM


@pytest.mark.slow
def test_smoke_grid_interrupted_resumed_and_reported(tmp_path):
    runs = tmp_path / "runs"
    specs = [replace(s, mode="serial") for s in grid("smoke")]  # the sweep's default mode
    first = runs / specs[0].run_id / "summary.json"
    argv = [sys.executable, "-m", "experiments.sweep", "smoke", "--runs-dir", str(runs),
            "--refresh", "2"]
    proc = subprocess.Popen(argv + ["--jobs", "1"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 300
    while not first.exists() and time.monotonic() < deadline:
        time.sleep(0.5)
    assert first.exists(), "the first smoke run did not finish"
    second_log = runs / specs[1].run_id / "sweep.log"
    while not second_log.exists() and time.monotonic() < deadline:  # the second run has started
        time.sleep(0.1)
    time.sleep(1)
    proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f"the sweep did not stop on SIGINT:\n{out}") from None
    assert proc.returncode == 130, out
    assert not (runs / specs[1].run_id / "summary.json").exists()
    stamp = first.stat().st_mtime_ns
    resumed = subprocess.run(argv + ["--jobs", "2"], capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stdout
    assert "1 already complete, 2 to run" in resumed.stdout
    assert first.stat().st_mtime_ns == stamp  # the finished run was not run again
    assert all((runs / s.run_id / "summary.json").exists() for s in specs)

    listing = subprocess.run(argv[:4] + ["--runs-dir", str(runs), "--list"],
                             capture_output=True, text=True).stdout
    assert listing.count("done ") == 3

    text = report(runs, tmp_path / "report")
    for spec in specs:  # recompute each main-table cell from the metrics file by hand
        evals = [json.loads(l) for l in (runs / spec.run_id / "metrics.jsonl").read_text().splitlines()
                 if '"kind": "eval"' in l]
        last = [e["mean_return"] for e in evals][-5:]
        assert f"| {spec.method} | ours | {np.mean(last):.1f} ± {np.std(last):.1f} (1 seed" in text
    pngs = {p.name for p in (tmp_path / "report").glob("*/*.png")}
    assert pngs == {"learning_curves.png", "lambda.png", "disagreement.png", "target_lambda.png",
                    "collision_rate.png", "final_scores.png"}


@pytest.mark.slow
def test_sigterm_stops_the_sweep_and_its_run(tmp_path):
    runs = tmp_path / "runs"
    log = runs / replace(grid("smoke")[0], mode="serial").run_id / "sweep.log"
    proc = subprocess.Popen([sys.executable, "-m", "experiments.sweep", "smoke", "--runs-dir",
                             str(runs)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 120
    while not log.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(1)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, out
    assert "interrupted: stopping the running runs" in out


def test_a_run_is_complete_only_with_a_summary_and_the_same_config(tmp_path):
    from experiments.sweep import is_complete

    spec = grid("smoke")[0]
    run_dir = tmp_path / spec.run_id
    run_dir.mkdir()
    saved = spec.config(str(tmp_path)).to_dict()
    (run_dir / "config.json").write_text(json.dumps(saved))
    assert not is_complete(spec, tmp_path)  # no summary yet: interrupted
    (run_dir / "summary.json").write_text("{}")
    assert is_complete(spec, tmp_path)
    del saved["cluster"]["placement"]  # made before the config had this field
    saved["cluster"]["retired_field"] = 1  # or after it lost one
    (run_dir / "config.json").write_text(json.dumps(saved))
    assert is_complete(spec, tmp_path)
    saved["guidance"]["lambda_max"] = 0.3  # a different experiment
    (run_dir / "config.json").write_text(json.dumps(saved))
    assert not is_complete(spec, tmp_path)


def test_a_failed_run_is_not_complete_and_an_interrupted_one_resumes_from_its_checkpoint(tmp_path):
    from common.run import rundir
    from experiments.sweep import command, is_complete, resumable

    spec = grid("smoke")[0]
    run_dir = tmp_path / spec.run_id
    run_dir.mkdir()
    (run_dir / "config.json").write_text(json.dumps(spec.config(str(tmp_path)).to_dict()))
    (run_dir / "summary.json").write_text(json.dumps({"status": "failed", "reason": "x"}))
    assert not is_complete(spec, tmp_path)  # a failed run is run again
    (run_dir / "summary.json").unlink()
    assert not resumable(spec, tmp_path, "serial")  # no checkpoint: from scratch
    assert "--resume" not in command(spec, "serial", tmp_path, 0, 2, resume=False)
    checkpoint = rundir.checkpoint_path(run_dir, "serial")
    checkpoint.parent.mkdir()
    checkpoint.write_bytes(b"")
    assert resumable(spec, tmp_path, "serial") and not resumable(spec, tmp_path, "cluster")
    argv = command(spec, "serial", tmp_path, 0, 2, resume=True)
    assert argv[argv.index("--config") + 1] == str(run_dir / "config.json") and "--resume" in argv
    cluster = command(spec, "cluster", tmp_path, 1, 2, resume=True)
    assert "--resume" in cluster and "--actors" not in cluster  # the run's own config decides


def test_a_committed_compact_result_counts_as_done(tmp_path):
    from experiments.sweep import is_complete

    spec = grid("smoke")[0]
    results = tmp_path / "results"
    (results / spec.run_id).mkdir(parents=True)
    (results / spec.run_id / "config.json").write_text(json.dumps(spec.config("runs").to_dict()))
    (results / spec.run_id / "summary.json").write_text(json.dumps({"status": "done"}))
    assert not is_complete(spec, tmp_path / "runs")
    assert is_complete(spec, tmp_path / "runs", results)
    (results / spec.run_id / "summary.json").write_text(json.dumps({"status": "failed"}))
    assert not is_complete(spec, tmp_path / "runs", results)


@pytest.mark.parametrize("n", [1, 3, 7])
def test_the_shards_of_a_grid_cover_it_exactly_once(n):
    from experiments.sweep import shard

    specs = grid("paper")
    parts = [shard(specs, f"{k}/{n}") for k in range(n)]
    assert sorted(s.run_id for part in parts for s in part) == sorted(s.run_id for s in specs)
    assert sum(map(len, parts)) == len(specs)
    for bad in ("3", f"{n}/{n}", "-1/2", "a/b"):
        with pytest.raises(ValueError, match="--shard"):
            shard(specs, bad)


def test_cluster_job_slots_get_disjoint_cpus():
    from experiments.sweep import cpu_groups

    assert cpu_groups([0, 1], 2) == [{0}, {1}]
    assert cpu_groups([0, 1, 2, 3, 4], 2) == [{0, 1}, {2, 3, 4}]
    assert cpu_groups([4, 5, 6], 1) == [{4, 5, 6}]
    with pytest.raises(ValueError, match="--jobs: cluster mode needs a CPU for each run"):
        cpu_groups([0, 1], 3)


def test_a_sweep_pins_each_slot_and_skips_a_run_another_sweep_holds(tmp_path, monkeypatch, capsys):
    """Slot k's run starts on cpus[k]; a queued run whose directory another process owns is
    neither started nor touched. The runs here are stand-ins that print their affinity."""
    import os

    import experiments.sweep as sweep_module
    from common.run import rundir

    specs, runs = grid("smoke"), tmp_path / "runs"
    held = runs / specs[0].run_id
    held.mkdir(parents=True)
    lock = rundir.own(held, "launcher")  # another sweep's live run
    before = {p.name: p.read_text() for p in held.iterdir()}
    assert rundir.is_live(held) and not rundir.is_live(runs / specs[1].run_id)
    stand_in = [sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"]
    monkeypatch.setattr(sweep_module, "command", lambda *args, **kwargs: stand_in)
    cpus = sorted(os.sched_getaffinity(0))
    slots = [{cpus[0]}, {cpus[-1]}]
    code = sweep_module.sweep("smoke", specs, runs, 2, "cluster", 2, 1e9, None, slots)
    out = capsys.readouterr().out
    assert code == 1  # the stand-ins write no summary, so they count as failed
    assert f"skip  {held.name}" in out and f"start {held.name}" not in out
    assert [(runs / s.run_id / "sweep.log").read_text().strip() for s in specs[1:3]] \
        == [str(sorted(slots[0])), str(sorted(slots[1]))]
    assert {p.name: p.read_text() for p in held.iterdir()} == before  # untouched
    lock.close()
    assert not rundir.is_live(held)


def test_a_clusters_router_gets_a_port_nothing_else_holds(monkeypatch):
    """Two sweeps on one machine: the second's router does not take the first's port."""
    import socket

    import experiments.sweep as sweep_module

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        monkeypatch.setattr(sweep_module, "CLUSTER_BASE_PORT", port)
        argv = sweep_module.command(grid("smoke")[0], "cluster", Path("runs"), 0, 2)
        assert int(argv[argv.index("--port") + 1]) > port
        with pytest.raises(RuntimeError, match=f"no free port on 127.0.0.1 in {port}-{port}"):
            sweep_module.free_port(port, tries=1)
