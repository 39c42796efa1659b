"""Which code made each run: provenance.json written by a real run, kept by the export, shown
per table by the report; repeats and serial runs set beside the cluster's, not replacing them."""

import json
import subprocess
from importlib import metadata

import torch

from common.run import provenance
from experiments.export import export_run
from experiments.report import report
from experiments.runs import load_run
from services.serial.trainer import SerialTrainer
from tests.conftest import small_config
from tests.test_experiments import write_run


def stamp(run_dir, commit: str, mode: str = "cluster", dirty: bool = False) -> None:
    (run_dir / provenance.FILENAME).write_text(json.dumps(
        {"mode": mode, "code": {"commit": commit, "dirty": dirty}, "versions": {},
         "machine": {}, "started": "2026-01-01T00:00:00Z"}))


def test_a_serial_run_records_its_commit_versions_and_machine_and_a_resume_appends(tmp_path):
    cfg = small_config("sac", tmp_path, steps=80)
    cfg.train.eval_episodes = 0
    run_dir = tmp_path / cfg.run_id
    SerialTrainer(cfg, quiet=True).run()
    saved = json.loads((run_dir / provenance.FILENAME).read_text())
    head = subprocess.run(["git", "-C", str(provenance.SOURCE_ROOT), "rev-parse", "HEAD"],
                          capture_output=True, text=True).stdout.strip()
    assert saved["mode"] == "serial" and saved["code"]["commit"] == head
    assert isinstance(saved["code"]["dirty"], bool)
    assert saved["versions"]["torch"] == metadata.version("torch") == torch.__version__
    assert set(provenance.PACKAGES) <= set(saved["versions"])
    assert saved["machine"]["cpus"] >= 1 and saved["machine"]["cpu"]
    again = provenance.record(run_dir, "serial", resume=True)
    assert again["started"] == saved["started"] and len(again["resumes"]) == 1
    assert load_run(run_dir).code == head[:7] + ("+dirty" if saved["code"]["dirty"] else "")


def test_the_export_keeps_provenance_and_older_results_read_as_unknown(tmp_path):
    made = write_run(tmp_path / "runs", "fixed", "severe", 42, [100.0] * 5)
    older = write_run(tmp_path / "runs", "fixed", "severe", 123, [80.0] * 5)
    stamp(made, "a" * 40, dirty=True)
    exported = export_run(made, tmp_path / "results")
    assert load_run(exported).code == "aaaaaaa+dirty" and load_run(exported).mode == "cluster"
    assert load_run(export_run(older, tmp_path / "results")).code == "unknown"
    provenance.record(made, "cluster", resume=False)  # resumed on other code, b > a
    run = load_run(made)
    assert run.code == provenance.code_label(run.provenance) != "unknown"


def test_a_table_names_its_commits_and_marks_a_mix(tmp_path):
    runs = tmp_path / "runs"
    for seed, commit in ((42, "a" * 40), (123, "a" * 40), (7, "b" * 40)):
        stamp(write_run(runs, "fixed", "severe", seed, [100.0] * 5), commit)
    text = report(runs, tmp_path / "o", plots=False)
    main = text.split("### Main results")[1].split("###")[0]
    assert "**Mixes 2 code versions**" in main
    assert "Code: aaaaaaa (2 runs), bbbbbbb (1 run)" in main
    stamp(runs / "fixed-severe-s7", "a" * 40)
    main = report(runs, tmp_path / "o", plots=False).split("### Main results")[1].split("###")[0]
    assert "Mixes" not in main and "Code: aaaaaaa (3 runs)" in main


def test_serial_runs_and_repeats_stand_beside_the_cluster_cell(tmp_path):
    runs = tmp_path / "runs"
    for seed, score in ((42, 100.0), (123, 120.0)):
        stamp(write_run(runs, "fixed", "severe", seed, [score] * 5), "a" * 40)
        serial = write_run(runs, "fixed", "severe", seed, [score - 50] * 5,
                           overrides=(("repeat", "x"),))
        stamp(serial, "c" * 40, mode="serial")
    text = report(runs, tmp_path / "o", plots=False)
    assert "## highway-v0, 15000 steps, eval every 1500 steps on 5 episodes\n" in text
    assert ", serial (Algorithm 1, policy lag 0), repeat x\n" in text
    side = text.split("each cell under each protocol")[1]
    assert "| fixed | severe | preset | cluster | s42 s123 | 110.0 | [100.0, 120.0] range, n=2 | " \
           "0.0 | aaaaaaa |" in side
    assert "| fixed | severe | preset | serial, repeat x | s42 s123 | 60.0 |" in side
    assert (tmp_path / "o" / "highway-v0-15000-ev1500x5-serial-repx").is_dir()
