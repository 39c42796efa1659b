"""What a finished run leaves: policy.pt (the actors and D, loadable with weights_only), a final
checkpoint from which it extends to more steps, and `experiments.evaluate` scoring the policy."""

import json
from pathlib import Path

import torch

from common.run import policy_file
from common.telemetry.metrics import read_metrics
from experiments.evaluate import main as evaluate_main
from experiments.evaluate import wilson
from services.serial.trainer import SerialTrainer
from tests.conftest import small_config


def finished_run(tmp_path, method="bagsac", steps=400):
    cfg = small_config(method, tmp_path, steps=steps)
    cfg.train.checkpoint_every = 200
    summary = SerialTrainer(cfg, quiet=True).run()
    return cfg, Path(summary["run_dir"])


def test_a_finished_run_keeps_its_policy_and_scores_it_as_its_last_evaluation(tmp_path, capsys):
    cfg, run_dir = finished_run(tmp_path)
    path = run_dir / policy_file.FILENAME
    saved = torch.load(path, weights_only=True)
    assert set(saved["modules"]) == {"control", "guiding", "distill"}
    assert saved["env_steps"] == 400 and json.loads(saved["config"])["method"] == "bagsac"
    assert saved["code"]["commit"] and path.stat().st_size < 1_000_000
    last_eval = [r for r in read_metrics(run_dir / "metrics.jsonl") if r["kind"] == "eval"][-1]
    out = tmp_path / "score.json"
    assert evaluate_main([str(run_dir), "--episodes", str(cfg.train.eval_episodes),
                          "--json", str(out)]) == 0
    score = json.loads(out.read_text())
    assert score["returns"] == last_eval["returns"]  # the same actor on the same scenarios
    assert "trained at mild, scored at mild" in capsys.readouterr().out
    assert evaluate_main([str(path), "--episodes", "2", "--level", "severe", "--set",
                          "pomdp.occlusion_mode=markov", "--json", str(out)]) == 0
    moved = json.loads(out.read_text())
    assert (moved["level"], moved["occlusion_mode"], moved["episodes"]) == ("severe", "markov", 2)


def test_a_damaged_policy_file_is_one_line_naming_it(tmp_path, capsys):
    bad = tmp_path / "policy.pt"
    bad.write_bytes(b"not a zip")
    assert evaluate_main([str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {bad}: not a readable policy file")
    assert evaluate_main([str(tmp_path / "none")]) == 2
    assert "no such policy file" in capsys.readouterr().err


def test_a_finished_run_extends_to_more_steps_from_its_final_checkpoint(tmp_path):
    cfg, run_dir = finished_run(tmp_path, method="sac", steps=300)
    longer = small_config("sac", tmp_path, steps=500)
    longer.train.checkpoint_every = 200
    summary = SerialTrainer(longer, quiet=True, resume=True).run()
    assert summary["status"] == "done" and summary["env_steps"] == 500
    records = list(read_metrics(run_dir / "metrics.jsonl"))
    steps = [r["env_step"] for r in records if r["kind"] == "step"]
    assert steps == list(range(500))  # continued where it stopped, nothing twice
    assert [r["kind"] for r in records].count("summary") == 1
    assert torch.load(run_dir / "policy.pt", weights_only=True)["env_steps"] == 500


def test_wilson_interval_of_a_proportion():
    low, high = wilson(0, 20)
    assert low == 0.0 and 0.16 < high < 0.17  # 0 of 20: [0, 16.1%]
    low, high = wilson(10, 20)
    assert 0.29 < low < 0.30 and 0.70 < high < 0.71


def test_a_policy_scored_at_every_level_fills_the_reports_transfer_table(tmp_path, capsys):
    from experiments.export import export_run
    from experiments.report import report
    from experiments.transfer import FILENAME
    from experiments.transfer import main as transfer_main

    cfg, run_dir = finished_run(tmp_path / "runs", method="sac", steps=300)
    (tmp_path / "runs" / "no-policy").mkdir()
    assert transfer_main([str(run_dir), str(tmp_path / "runs" / "no-policy"),
                          "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert "skipped: " in out and "trained at mild; full " in out  # full: no occlusion, no noise
    saved = json.loads((run_dir / FILENAME).read_text())
    assert set(saved["scores"]) == {"full", "mild", "moderate", "severe", "blackout"}
    assert saved["scores"]["blackout"]["occlusion_mode"] == "blackout"
    full, mild = (saved["scores"][lv]["mean_return"] for lv in ("full", "mild"))
    exported = export_run(run_dir, tmp_path / "results")
    assert (exported / FILENAME).exists() and (exported / "policy.pt").exists()
    text = report(tmp_path / "results", tmp_path / "o", plots=False)
    table = text.split("### Transfer")[1].split("###")[0]
    assert f"| mild | 1 | {full:.1f} | {mild:.1f} |" in table and table.count("| sac |") == 1
    assert "over 2 episodes" in table


def test_the_video_shows_the_episode_with_the_occluded_vehicles_outlined(tmp_path, capsys):
    import imageio.v2 as imageio
    import numpy as np

    from experiments.video import OCCLUDED_RGB

    _, run_dir = finished_run(tmp_path, method="sac", steps=300)
    video = tmp_path / "drive.mp4"
    assert evaluate_main([str(run_dir), "--episodes", "1", "--level", "severe",
                          "--video", str(video)]) == 0
    frames = int(capsys.readouterr().out.split("video: ")[1].split("(")[1].split()[0])
    read = imageio.mimread(video, memtest=False)
    assert len(read) == frames > 1 and read[0].ndim == 3
    red = [np.all(np.abs(f.astype(int) - OCCLUDED_RGB) < 60, axis=-1).sum() for f in read]
    assert max(red) > 20  # at severe occlusion some neighbour is outlined (lossy codec: near)
