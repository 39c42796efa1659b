"""`python -m experiments.slurm GRID --tasks N [--time 04:00:00] [--partition P] [--submit]`:
a grid as a Slurm array job of N tasks, task K running `experiments.sweep GRID --shard K/N`
in this checkout, one run at a time on the CPUs Slurm gives it.

The script (written to runs/slurm/<grid>.sbatch, submitted with --submit) asks Slurm for a
signal two minutes before the time limit; the task then requeues itself and stops its sweep,
and the requeued task resumes every interrupted run from its last checkpoint, as a sweep does.
Runs go to the shared runs/ (each run directory has one owner, so two tasks never run one
run); `make export` and `make report` then read them as from one machine.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
from pathlib import Path

from experiments.grids import GRIDS

ROOT = Path(__file__).resolve().parent.parent
TEMPLATE = """#!/usr/bin/env bash
#SBATCH --job-name=bagsac-{grid}
#SBATCH --array=0-{last}
#SBATCH --cpus-per-task={cpus}
#SBATCH --time={time}
#SBATCH --output={logs}/%A_%a.out
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --signal=B:USR1@120
{partition}
# Task K of N runs every N-th run of the grid from the K-th; near the time limit it requeues
# itself and stops its sweep, and the requeued task resumes the interrupted run.
set -u
cd {root}
requeue() {{
  scontrol requeue "${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}"
  kill -TERM "$sweep" 2>/dev/null
}}
trap requeue USR1
{python} -m experiments.sweep {grid} --shard "${{SLURM_ARRAY_TASK_ID}}/{tasks}" --jobs 1 \\
    --runs-dir {runs} --refresh 60 {extra} &
sweep=$!
wait "$sweep"; status=$?
wait "$sweep" 2>/dev/null  # a trapped signal interrupts the first wait
exit $status
"""


def script(grid: str, tasks: int, time: str, cpus: int, partition: str | None, runs: Path,
           extra: list[str]) -> str:
    """The sbatch script of `grid` split over `tasks` array tasks."""
    return TEMPLATE.format(
        grid=grid, last=tasks - 1, tasks=tasks, time=time, cpus=cpus,
        partition=f"#SBATCH --partition={partition}" if partition else "",
        logs=runs / "slurm", root=shlex.quote(str(ROOT)), python=shlex.quote(sys.executable),
        runs=shlex.quote(str(runs)), extra=" ".join(shlex.quote(a) for a in extra))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.slurm", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("grid", choices=list(GRIDS))
    parser.add_argument("--tasks", type=int, required=True, help="array tasks (shards)")
    parser.add_argument("--time", default="04:00:00", help="each task's time limit")
    parser.add_argument("--cpus", type=int, default=2, help="CPUs per task")
    parser.add_argument("--partition")
    parser.add_argument("--runs-dir", type=Path, default=ROOT / "runs")
    parser.add_argument("--submit", action="store_true", help="sbatch it (else only write it)")
    args, extra = parser.parse_known_args(argv)  # the rest goes to experiments.sweep
    if not 1 <= args.tasks <= len(GRIDS[args.grid]):
        parser.error(f"--tasks: between 1 and the grid's {len(GRIDS[args.grid])} runs")
    runs = args.runs_dir.resolve()
    (runs / "slurm").mkdir(parents=True, exist_ok=True)
    path = runs / "slurm" / f"{args.grid}.sbatch"
    path.write_text(script(args.grid, args.tasks, args.time, args.cpus, args.partition, runs, extra))
    print(f"wrote {path}")
    if args.submit:
        done = subprocess.run(["sbatch", "--parsable", str(path)], capture_output=True, text=True)
        if done.returncode:
            print(f"sbatch failed: {done.stderr.strip()}", file=sys.stderr)
            return 1
        print(f"submitted job {done.stdout.strip()}: {args.tasks} tasks; squeue -j "
              f"{done.stdout.strip().split(';')[0]} shows them, {runs / 'slurm'} holds their logs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
