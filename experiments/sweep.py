"""`python -m experiments.sweep GRID [--jobs N] [--mode serial|cluster] [--update U]
[--shard K/N] [--match GLOB] [--repeat TAG]`: run a named grid, or one shard or slice of it.

A serial run's id ends `-serial` and a repeat's `-rep<TAG>`, so the same cell made serially,
on the cluster, or again under a tag are runs of their own, reported side by side.

Runs already complete (status done in `summary.json`, beside a config equal to the spec's,
under the runs directory or as a compact result under `--results`) are skipped, so an
interrupted grid resumes where it stopped; an interrupted run continues from its last
checkpoint (`--resume`), or starts again from scratch when it has none. Up to `--jobs` runs go
at once. In cluster mode each job slot's processes are held to CPUs of their own (the
machine's CPUs cut into `--jobs` parts, so at most one run per CPU), and the cluster's
placement arranges its processes inside them: a paper-protocol cluster keeps 1.0-1.5 of 2
cores busy, so two at a time use the rest. A queued run that another sweep sharing the runs
directory has finished or holds by the time it is reached is skipped, and each cluster's
router takes the first free port from 7800 + its slot, so sweeps may share a machine too.
Overall progress and an ETA are printed every `--refresh` seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from fnmatch import fnmatchcase
from pathlib import Path

from common.config import UPDATE_MODES, config_differences
from common.run import rundir
from experiments.grids import GRIDS, RunSpec, grid

CLUSTER_BASE_PORT = 7800
STOP_TIMEOUT_S = 60.0  # a run still alive this long after SIGTERM is killed


def same_config(spec: RunSpec, runs_dir: Path) -> bool:
    """Whether the run directory holds this spec's config."""
    try:
        saved = json.loads((runs_dir / spec.run_id / "config.json").read_text())
    except (OSError, ValueError):
        return False
    return not config_differences(spec.config(str(runs_dir)).to_dict(), saved,
                                  across_versions=True)


def is_complete(spec: RunSpec, runs_dir: Path, results: Path | None = None) -> bool:
    """Whether the spec's run is done: in `runs_dir`, or as a compact result in `results`
    (experiments.export; committed results count, so another machine does not rerun them)."""
    return any(same_config(spec, d) and rundir.status_of(d / spec.run_id) == "done"
               for d in (runs_dir, results) if d is not None)


def cpu_groups(cpus: list[int], jobs: int) -> list[set[int]]:
    """The CPUs of each cluster-mode job slot: `cpus` cut into `jobs` disjoint, contiguous
    parts, as even as they divide; ValueError when there are fewer CPUs than jobs."""
    if not 1 <= jobs <= len(cpus):
        raise ValueError(f"--jobs: cluster mode needs a CPU for each run at once; "
                         f"{jobs} asked, {len(cpus)} CPU(s) here")
    n = len(cpus)
    return [set(cpus[k * n // jobs:(k + 1) * n // jobs]) for k in range(jobs)]


def shard(specs: list[RunSpec], text: str) -> list[RunSpec]:
    """Every N-th spec from the K-th, for `--shard K/N` (K in 0..N-1): N hosts, or a job
    array of N tasks, each take one shard and together run the grid exactly once."""
    k, sep, n = text.partition("/")
    if not (sep and k.isdigit() and n.isdigit() and 0 <= int(k) < int(n)):
        raise ValueError(f"--shard: expected K/N with 0 <= K < N, got {text!r}")
    return specs[int(k)::int(n)]


def resumable(spec: RunSpec, runs_dir: Path, mode: str) -> bool:
    """An interrupted run of this spec with a checkpoint of the process that resumes it."""
    process = "serial" if mode == "serial" else "learner-0"
    return (same_config(spec, runs_dir)
            and rundir.checkpoint_path(runs_dir / spec.run_id, process).exists())


def free_port(start: int, tries: int = 100) -> int:
    """The first port from `start` that nothing on 127.0.0.1 holds (another sweep's router,
    say), for a cluster's router; RuntimeError when none of `tries` is free."""
    for port in range(start, start + tries):
        with socket.socket() as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError(f"no free port on 127.0.0.1 in {start}-{start + tries - 1} for a cluster's router")


def command(spec: RunSpec, mode: str, runs_dir: Path, slot: int, actors: int,
            resume: bool = False) -> list[str]:
    config = (["--config", str(runs_dir / spec.run_id / "config.json"), "--resume"] if resume
              else spec.cli_args())
    if mode == "serial":
        return [sys.executable, "-m", "services.serial", *config, "--runs-dir",
                str(runs_dir), "--set", "train.progress_every=1000"]
    return [sys.executable, "-m", "services.launcher", "up", *config, "--runs-dir",
            str(runs_dir), *([] if resume else ["--actors", str(actors)]),
            "--port", str(free_port(CLUSTER_BASE_PORT + slot)), "--refresh", "30"]


def last_env_step(run_dir: Path) -> int:
    """The newest env step in a running run's metrics file (0 before the first record)."""
    path = run_dir / "metrics.jsonl"
    try:
        with path.open("rb") as f:
            f.seek(max(path.stat().st_size - 4096, 0))
            lines = f.read().splitlines()
    except OSError:
        return 0
    for line in reversed(lines):
        try:
            return int(json.loads(line)["env_step"])
        except (ValueError, KeyError):
            continue
    return 0


@dataclass
class Running:
    spec: RunSpec
    proc: subprocess.Popen
    slot: int
    started: float


def stop(running: list[Running], timeout_s: float = STOP_TIMEOUT_S) -> list[str]:
    """SIGTERM every running run, wait up to `timeout_s` for them all, SIGKILL the rest; the
    ids of the killed ones (a serial run dies at once, a cluster stops its services first)."""
    for r in running:
        r.proc.terminate()
    deadline = time.monotonic() + timeout_s
    killed = []
    for r in running:
        try:
            r.proc.wait(timeout=max(deadline - time.monotonic(), 0.0))
        except subprocess.TimeoutExpired:
            r.proc.kill()
            r.proc.wait()
            killed.append(r.spec.run_id)
    return killed


def fmt_duration(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else \
        f"{seconds // 60}m{seconds % 60:02d}s"


def sweep(name: str, specs: list[RunSpec], runs_dir: Path, jobs: int, mode: str, actors: int,
          refresh: float, results: Path | None = None, cpus: list[set[int]] | None = None) -> int:
    """Run `specs` not yet complete, `jobs` at a time, slot k of a cluster on `cpus[k]` when
    given; returns 1 when any run failed."""
    todo = [s for s in specs if not is_complete(s, runs_dir, results)]
    total_steps = sum(s.steps for s in todo)
    print(f"grid {name}: {len(specs)} runs, {len(specs) - len(todo)} already complete, "
          f"{len(todo)} to run ({total_steps} env steps), {jobs} at a time, {mode} mode", flush=True)
    running: list[Running] = []
    failed: list[str] = []
    done_steps = 0
    start = last_print = time.monotonic()
    queue = list(todo)
    try:
        while queue or running:
            free = sorted(set(range(jobs)) - {r.slot for r in running})
            while queue and free:
                spec = queue.pop(0)
                run_dir = runs_dir / spec.run_id
                if is_complete(spec, runs_dir, results) or rundir.is_live(run_dir):
                    print(f"  skip  {spec.run_id} (finished or running in another sweep)", flush=True)
                    total_steps -= spec.steps
                    continue
                slot = free.pop(0)
                resume = resumable(spec, runs_dir, mode)
                if not resume:
                    shutil.rmtree(run_dir, ignore_errors=True)  # no checkpoint: start over
                    run_dir.mkdir(parents=True)
                log = (run_dir / "sweep.log").open("a" if resume else "w")
                pin = (lambda group=cpus[slot]: os.sched_setaffinity(0, group)) if cpus else None
                proc = subprocess.Popen(command(spec, mode, runs_dir, slot, actors, resume), stdout=log,
                                        stderr=subprocess.STDOUT, preexec_fn=pin,
                                        env={**os.environ, "PYTHONUNBUFFERED": "1"})
                running.append(Running(spec, proc, slot, time.monotonic()))
                print(f"  {'resume' if resume else 'start'} {spec.run_id}", flush=True)
            for r in list(running):
                if r.proc.poll() is None:
                    continue
                running.remove(r)
                done_steps += r.spec.steps
                ok = r.proc.returncode == 0 and is_complete(r.spec, runs_dir)
                if not ok:
                    failed.append(r.spec.run_id)
                log = runs_dir / r.spec.run_id / "sweep.log"
                status = "done " if ok else f"FAILED (code {r.proc.returncode}; see {log})"
                print(f"  {status} {r.spec.run_id} in {fmt_duration(time.monotonic() - r.started)}",
                      flush=True)
            now = time.monotonic()
            if now - last_print >= refresh and running:
                last_print = now
                in_flight = {r.spec.run_id: last_env_step(runs_dir / r.spec.run_id) for r in running}
                progressed = done_steps + sum(in_flight.values())
                rate = progressed / max(now - start, 1e-9)
                eta = (total_steps - progressed) / rate if rate > 0 else float("inf")
                finished = len(todo) - len(queue) - len(running)
                print(f"[{fmt_duration(now - start)}] {finished}/{len(todo)} done, "
                      f"{progressed}/{total_steps} env steps ({rate:.0f}/s), ETA "
                      f"{fmt_duration(eta) if eta != float('inf') else '?'} | "
                      + ", ".join(f"{k} @{v}" for k, v in in_flight.items()), flush=True)
            time.sleep(0.5)
    except KeyboardInterrupt:
        print("interrupted: stopping the running runs (they restart on the next sweep)", flush=True)
        for run_id in stop(running):
            print(f"  {run_id} was still running {STOP_TIMEOUT_S:.0f} s after SIGTERM: killed",
                  flush=True)
        return 130
    print(f"grid {name}: finished in {fmt_duration(time.monotonic() - start)}"
          + (f"; failed: {', '.join(failed)}" if failed else ""), flush=True)
    return 1 if failed else 0


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.sweep", description=__doc__)
    parser.add_argument("grid", choices=list(GRIDS))
    parser.add_argument("--jobs", type=int, default=1,
                        help="runs at once (in cluster mode each on CPUs of its own); 0: one per core")
    parser.add_argument("--mode", choices=["serial", "cluster"], default="serial")
    parser.add_argument("--actors", type=int, default=2, help="actors per run in cluster mode")
    parser.add_argument("--runs-dir", type=Path, default=Path("runs"))
    parser.add_argument("--refresh", type=float, default=30.0, help="seconds between progress lines")
    parser.add_argument("--list", action="store_true", help="print the grid's run ids and exit")
    parser.add_argument("--update", choices=UPDATE_MODES,
                        help="sac.update of every run (default: the preset's, manual)")
    parser.add_argument("--results", type=Path, default=Path("results"),
                        help="compact results whose runs count as done (default results/)")
    parser.add_argument("--shard", metavar="K/N",
                        help="run every N-th run of the grid from the K-th (K = 0..N-1)")
    parser.add_argument("--match", metavar="GLOB", action="append", default=[],
                        help="only the runs whose id matches GLOB, e.g. 'bagsac-severe-*' "
                             "(repeatable: any of them)")
    parser.add_argument("--repeat", metavar="TAG", default="",
                        help="make every run again beside its first, under run ids ending -repTAG")
    args = parser.parse_args(argv)
    if not args.repeat.isalnum() and args.repeat:
        parser.error(f"--repeat: letters and digits only, got {args.repeat!r}")
    # Ctrl-C or SIGTERM stops the running runs, also when started in the background (where
    # SIGINT is inherited ignored) or by a supervisor that sends SIGTERM
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupt)
    specs = [replace(s, mode=args.mode, repeat=args.repeat) for s in grid(args.grid, args.update)]
    if args.match:
        specs = [s for s in specs if any(fnmatchcase(s.run_id, glob) for glob in args.match)]
    if args.shard:
        try:
            specs = shard(specs, args.shard)
        except ValueError as exc:
            parser.error(str(exc))
    if args.list:
        for spec in specs:
            mark = "done" if is_complete(spec, args.runs_dir, args.results) else "todo"
            print(f"{mark}  {spec.run_id}")
        return 0
    if args.jobs < 0:
        parser.error("--jobs must be >= 0")
    jobs, cpus = args.jobs or os.cpu_count() or 1, None
    if args.mode == "cluster" and jobs > 1:
        try:
            cpus = cpu_groups(sorted(os.sched_getaffinity(0)), jobs)
        except ValueError as exc:
            parser.error(str(exc))
    return sweep(args.grid, specs, args.runs_dir, jobs, args.mode, args.actors, args.refresh,
                 args.results, cpus)


if __name__ == "__main__":
    raise SystemExit(main())
