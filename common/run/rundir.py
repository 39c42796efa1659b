"""A run directory's life: a fresh start never reuses a finished run and clears an interrupted
one's outputs; a resume needs the same config and a checkpoint to continue from."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
from pathlib import Path
from typing import IO

from common.config import ConfigError, RunConfig, config_differences

CHECKPOINTS = "checkpoints"
CONFIG = "config.json"
OUTPUTS = ("metrics.jsonl", "summary.json", "pids.json")


def run_dir_of(cfg: RunConfig) -> Path:
    """A run's directory: `<runs_dir>/<run_id>`."""
    return Path(cfg.runs_dir) / cfg.run_id


def write_config(run_dir: Path, cfg: RunConfig) -> Path:
    """Write the run's config.json (what a resume and every joining service check against)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / CONFIG
    path.write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    return path


def checkpoint_path(run_dir: Path, process: str) -> Path:
    return run_dir / CHECKPOINTS / f"{process}.pt"


class LockHeld(ConfigError):
    """A lock someone else holds; `holder` says who ("learner pid 123")."""

    def __init__(self, message: str, holder: str):
        super().__init__(message)
        self.holder = holder


def hold_writer_lock(run_dir: Path, writer: str, label: str | None = None) -> IO[str]:
    """An exclusive lock on `run_dir/<writer>.lock`, held while the returned file stays open
    (the OS drops it when the process ends, however it ends), marked `<label> pid <pid>`. A
    second process that would write the same files, say a stray learner joining a run as it
    ends, gets a LockHeld (a ConfigError) instead of truncating them."""
    path = run_dir / f"{writer}.lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = path.open("a+")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.seek(0)
        holder = lock.read().strip() or "another process"
        lock.close()
        raise LockHeld(f"run_id: {holder} already writes the {writer}'s files in {run_dir}",
                       holder) from None
    lock.seek(0)
    lock.truncate()
    lock.write(f"{label or writer} pid {os.getpid()}")
    lock.flush()
    return lock


OWNER = "owner"  # the lock of whoever runs the run: `make up`'s launcher or the serial trainer
WRITERS = ("learner",)  # processes that write the run's files under a lock of their own


def is_live(run_dir: Path) -> bool:
    """Whether a live process owns `run_dir` (holds its owner lock); neither takes nor marks it."""
    try:
        with (run_dir / f"{OWNER}.lock").open("r") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released as the file closes
    except FileNotFoundError:
        return False
    except BlockingIOError:
        return True
    return False


def own(run_dir: Path, owner: str) -> IO[str]:
    """Take `run_dir` for this process (`owner`: launcher or serial) before anything in it is
    written, deleted or bound: held while the returned file stays open. ConfigError naming the
    live owner's pid when another process holds the run, or when a learner or serial trainer
    still writes it (a learner whose launcher was killed)."""
    try:
        lock = hold_writer_lock(run_dir, OWNER, label=owner)
    except ConfigError as exc:
        raise ConfigError(f"run_id: run {run_dir.name} is live: {exc.holder} owns {run_dir}; "
                          "nothing was changed (make down stops it)") from None
    for writer in WRITERS:
        try:
            hold_writer_lock(run_dir, writer).close()
        except ConfigError as exc:
            lock.close()
            raise ConfigError(f"run_id: run {run_dir.name} is live: {exc.holder} writes {run_dir}; "
                              "nothing was changed (make down stops it)") from None
    return lock


def status_of(run_dir: Path) -> str | None:
    """The status in a run's summary.json ("done", "failed"), or None when it has none."""
    try:
        return json.loads((run_dir / "summary.json").read_text()).get("status", "done")
    except (OSError, ValueError):
        return None


def prepare(run_dir: Path, cfg: RunConfig, resume: bool, process: str) -> dict | None:
    """Get `run_dir` ready for a fresh start, or for a resume of `process`, whose checkpoint it
    reads and returns; ConfigError (or CheckpointError, for a damaged checkpoint) if it can't,
    with nothing in the run changed."""
    if resume:
        try:
            saved = json.loads((run_dir / CONFIG).read_text())
        except (OSError, ValueError):
            raise ConfigError(f"run_id: no run {cfg.run_id!r} to resume in {run_dir}") from None
        differing = config_differences(cfg.to_dict(), saved, across_versions=True)
        saved_steps = saved.get("train", {}).get("total_steps", cfg.train.total_steps)
        extends = cfg.train.total_steps > saved_steps
        if extends:  # continuing a run to more steps, from its latest (or final) checkpoint
            differing.remove("train.total_steps")
        if differing:
            raise ConfigError(f"{differing[0]}: differs from the config of the run to resume "
                              f"({len(differing)} field(s) differ)")
        if status_of(run_dir) == "done" and not extends:
            raise ConfigError(f"run_id: run {cfg.run_id!r} is finished; nothing to resume "
                              f"(a larger train.total_steps extends it)")
        if not checkpoint_path(run_dir, process).exists():
            raise ConfigError(f"run_id: run {cfg.run_id!r} has no checkpoint of {process} yet "
                              f"(train.checkpoint_every={cfg.train.checkpoint_every}); start it again")
        from common.run import checkpoint  # torch: only a resume reads one (the launcher's
        state = checkpoint.load(checkpoint_path(run_dir, process))  # start stays torch-free)
        (run_dir / "summary.json").unlink(missing_ok=True)
        return state
    if status_of(run_dir) == "done":
        raise ConfigError(f"run_id: run {cfg.run_id!r} is finished ({run_dir / 'summary.json'}); "
                          "choose another --run-id")
    if run_dir.exists():
        for name in OUTPUTS:
            (run_dir / name).unlink(missing_ok=True)
        for rrd in run_dir.glob("*.rrd"):
            rrd.unlink()
        shutil.rmtree(run_dir / CHECKPOINTS, ignore_errors=True)
        shutil.rmtree(run_dir / "logs", ignore_errors=True)
    return None
