"""The Slurm array job: each task sweeps its shard of the grid; the whole path against a real
single-node Slurm is deploy/slurm/check.sh (docs/testing.md)."""

import os
import subprocess
from pathlib import Path

import pytest

from experiments.grids import grid
from experiments.slurm import main as slurm_main


def test_each_array_task_sweeps_its_own_shard(tmp_path, capsys):
    assert slurm_main(["smoke", "--tasks", "2", "--runs-dir", str(tmp_path), "--list"]) == 0
    path = tmp_path / "slurm" / "smoke.sbatch"
    text = path.read_text()
    assert "#SBATCH --array=0-1" in text and "#SBATCH --requeue" in text
    assert "#SBATCH --signal=B:USR1@120" in text and "scontrol requeue" in text
    ids = [s.run_id for s in grid("smoke")]
    for task, expected in ((0, ids[0::2]), (1, ids[1::2])):
        env = dict(os.environ, SLURM_ARRAY_TASK_ID=str(task), SLURM_ARRAY_JOB_ID="7")
        done = subprocess.run(["bash", str(path)], capture_output=True, text=True, env=env,
                              timeout=120)
        assert done.returncode == 0, done.stderr
        listed = [line.split()[1].removesuffix("-serial") for line in done.stdout.splitlines()]
        assert listed == expected


def test_a_task_count_beyond_the_grid_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as refused:
        slurm_main(["smoke", "--tasks", "4", "--runs-dir", str(tmp_path)])
    assert refused.value.code == 2
    assert "--tasks: between 1 and the grid's 3 runs" in capsys.readouterr().err
    assert not Path(tmp_path / "slurm" / "smoke.sbatch").exists()
