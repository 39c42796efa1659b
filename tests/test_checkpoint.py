"""Checkpoint and resume: a serial run killed with -9 and resumed writes exactly the records of
the same run uninterrupted; run directories are never silently reused."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from common.algo.replay import ReplayBuffer
from common.config import ConfigError
from common.run import checkpoint, rundir
from common.telemetry.metrics import read_metrics
from services.serial.trainer import SerialTrainer
from tests.conftest import small_config

TIMING = {"wall", "wall_seconds", "train_seconds", "eval_seconds", "env_steps_per_s",
          "updates_per_s", "checkpoint_seconds", "run_dir", "run_id"}


def records(run_dir: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in read_metrics(run_dir / "metrics.jsonl")]


def serial_argv(runs: Path, run_id: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "services.serial", "--method", "bagsac", "--level", "severe",
            "--env", "highway-fast-v0", "--seed", "3", "--steps", "700", "--run-id", run_id,
            "--runs-dir", str(runs), "--quiet", "--set", "sac.learning_starts=64",
            "--set", "sac.batch_size=64", "--set", "ensemble.batch_size=64",
            "--set", "sac.hidden_size=32", "--set", "guidance.warmup_steps=150",
            "--set", "train.eval_every=250", "--set", "train.eval_episodes=1",
            "--set", "train.checkpoint_every=300", "--set", 'env.highway_config={"duration": 8}',
            *extra]


@pytest.mark.slow
def test_a_killed_serial_run_resumes_to_exactly_the_uninterrupted_records(tmp_path):
    whole = subprocess.run(serial_argv(tmp_path, "whole"), capture_output=True, text=True, timeout=300)
    assert whole.returncode == 0, whole.stderr[-2000:]

    run_dir = tmp_path / "cut"
    proc = subprocess.Popen(serial_argv(tmp_path, "cut"), stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + 240
    while not (rundir.checkpoint_path(run_dir, "serial").exists() and
               max((r["env_step"] for r in read_metrics(run_dir / "metrics.jsonl")), default=0) > 450):
        assert proc.poll() is None and time.monotonic() < deadline, "no checkpoint before the end"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)  # past the checkpoint at 300: ~150 steps to throw away
    proc.wait()
    assert not (run_dir / "summary.json").exists()

    resumed = subprocess.run([sys.executable, "-m", "services.serial", "--config",
                              str(run_dir / "config.json"), "--resume", "--quiet"],
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    want, got = records(tmp_path / "whole"), records(run_dir)
    assert len(got) == len(want)
    for a, b in zip(want, got):
        assert a == b
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "done"


def test_a_finished_run_is_never_reused_and_an_interrupted_one_starts_clean(tmp_path):
    cfg = small_config("sac", tmp_path, steps=70)
    SerialTrainer(cfg, quiet=True).run()
    with pytest.raises(ConfigError, match="is finished"):
        SerialTrainer(cfg, quiet=True)
    with pytest.raises(ConfigError, match="is finished; nothing to resume"):
        SerialTrainer(cfg, quiet=True, resume=True)

    run_dir = tmp_path / cfg.run_id
    (run_dir / "summary.json").unlink()  # as if it had been killed before the end
    stale = len(list(read_metrics(run_dir / "metrics.jsonl")))
    summary = SerialTrainer(cfg, quiet=True).run()
    assert summary["status"] == "done"
    assert len(list(read_metrics(run_dir / "metrics.jsonl"))) == stale  # not appended to
    assert sorted(p.name for p in run_dir.glob("*.rrd")) == ["serial.rrd"]


def test_resume_needs_the_same_config_and_a_checkpoint(tmp_path):
    cfg = small_config("sac", tmp_path, steps=70)
    cfg.train.checkpoint_every = 0
    trainer = SerialTrainer(cfg, quiet=True)
    trainer.close()
    with pytest.raises(ConfigError, match="has no checkpoint of serial"):
        SerialTrainer(cfg, quiet=True, resume=True)
    cfg.sac.tau = 0.01
    with pytest.raises(ConfigError, match="^sac.tau: differs from the config of the run to resume"):
        SerialTrainer(cfg, quiet=True, resume=True)


def test_checkpoint_files_round_trip_tensors_generators_and_a_replay(tmp_path):
    replay = ReplayBuffer(1000, {"x": (3,), "r": ()}, seed=1)
    replay.add_batch({"x": np.ones((700, 3), np.float32), "r": np.arange(700, dtype=np.float32)})
    replay.sample(5)
    checkpoint.save(tmp_path / "c.pt", {"replay": replay.state_dict(), "rng": checkpoint.global_rng_state()})
    assert not list(tmp_path.glob("*.tmp"))  # written, then renamed
    copy = ReplayBuffer(1000, {"x": (3,), "r": ()}, seed=99)
    copy.load_state_dict(checkpoint.load(tmp_path / "c.pt")["replay"])
    assert (copy.size, copy.cursor) == (700, 700)
    assert np.array_equal(copy.data["r"][:700], replay.data["r"][:700])
    assert np.array_equal(copy.sample(16)["r"], replay.sample(16)["r"])  # same sampler state


def test_a_second_writer_of_a_run_is_refused_until_the_first_ends(tmp_path):
    """The learner's lock on its run directory: a second learner (another process, or another
    open of the file here) gets one line naming the holder; once the first lets go, or dies
    (the OS drops a dead process's lock), the run can be written again."""
    first = rundir.hold_writer_lock(tmp_path, "learner")
    with pytest.raises(ConfigError, match=rf"run_id: learner pid {os.getpid()} already writes"):
        rundir.hold_writer_lock(tmp_path, "learner")
    first.close()
    rundir.hold_writer_lock(tmp_path, "learner").close()

    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from pathlib import Path; from common.run import rundir; "
        f"lock = rundir.hold_writer_lock(Path({str(tmp_path)!r}), 'learner'); print('held', flush=True); "
        "time.sleep(60)")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ConfigError, match=rf"learner pid {holder.pid} already writes"):
            rundir.hold_writer_lock(tmp_path, "learner")
        holder.kill()
        holder.wait(timeout=10)
        rundir.hold_writer_lock(tmp_path, "learner").close()  # a killed holder holds nothing
    finally:
        holder.kill()


def test_a_run_saved_by_older_code_resumes_but_a_changed_value_is_refused(tmp_path):
    """A field the saved config lacks (added to the code since, its default the old behaviour)
    does not block a resume; a field whose value differs does, named."""
    cfg = small_config("bagsac", tmp_path)
    run_dir = tmp_path / cfg.run_id
    run_dir.mkdir(parents=True)
    saved = cfg.to_dict()
    del saved["pomdp"]["mean_blind_steps"], saved["pomdp"]["blind_noise_std"]
    (run_dir / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ConfigError, match="no checkpoint"):  # past the config check
        rundir.prepare(run_dir, cfg, resume=True, process="serial")
    saved["sac"]["gamma"] = 0.5
    (run_dir / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ConfigError, match="^sac.gamma: differs"):
        rundir.prepare(run_dir, cfg, resume=True, process="serial")


@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_a_damaged_checkpoint_on_resume_is_one_line_and_changes_nothing(tmp_path, damage):
    import hashlib

    cfg = small_config("sac", tmp_path, steps=250)
    cfg.train.checkpoint_every = 200
    SerialTrainer(cfg, quiet=True).run()
    run_dir = tmp_path / cfg.run_id
    (run_dir / "summary.json").unlink()  # as if stopped after a checkpoint
    path = rundir.checkpoint_path(run_dir, "serial")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2] if damage == "truncated" else b"\x00garbage" * 64)

    def files() -> dict[str, str]:
        return {str(p.relative_to(run_dir)): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(run_dir.rglob("*")) if p.is_file() and p.suffix != ".lock"}

    before = files()
    argv = [sys.executable, "-m", "services.serial", "--config", str(run_dir / "config.json"),
            "--resume", "--quiet"]
    for _ in range(2):  # the first refusal left the run unowned: the second is refused alike
        done = subprocess.run(argv, capture_output=True, text=True, timeout=120)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and done.stdout == "" and len(lines) == 1, done.stderr
        assert lines[0].startswith(f"resume error: {path}: not a readable checkpoint")
    assert files() == before
