"""Runs per hour of a grid slice, `make experiment JOBS=2` serial against cluster, on this
machine: the same paper-protocol runs (bagsac, severe, two seeds, 50K steps, the compiled
update) swept in each mode into a scratch directory, one mode after the other, with a
single-thread sgemm rate taken before and after to show the machine's speed did not move.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch

from bench.throughput import OUT

SLICE = ("bagsac-severe-highway-s42-*", "bagsac-severe-highway-s123-*")
MODES = ("serial", "cluster")


def sgemm_gflop_per_s(n: int = 512, seconds: float = 2.0) -> float:
    """One thread's float32 matmul rate at n x n x n."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        a, b = torch.randn(n, n), torch.randn(n, n)
        torch.mm(a, b)
        count, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            torch.mm(a, b)
            count += 1
        return 2 * n ** 3 * count / (time.perf_counter() - t0) / 1e9
    finally:
        torch.set_num_threads(threads)


def sweep_seconds(mode: str, runs_dir: Path, jobs: int) -> float:
    """Wall seconds of the slice swept afresh in `mode`, `jobs` runs at a time."""
    argv = [sys.executable, "-m", "experiments.sweep", "synchronous", "--mode", mode,
            "--jobs", str(jobs), "--update", "compiled", "--runs-dir", str(runs_dir),
            "--results", str(runs_dir), "--refresh", "60"]
    for glob in SLICE:
        argv += ["--match", glob]
    t0 = time.monotonic()
    subprocess.run(argv, check=True)
    return time.monotonic() - t0


def measure(jobs: int = 2) -> dict[str, Any]:
    runs = OUT / "grid-runs"
    before = sgemm_gflop_per_s()
    rows = {}
    for mode in MODES:
        seconds = sweep_seconds(mode, runs / mode, jobs)
        rows[mode] = {"seconds": seconds, "runs": len(SLICE),
                      "runs_per_hour": 3600 * len(SLICE) / seconds}
    return {"slice": list(SLICE), "jobs": jobs, "modes": rows,
            "serial_over_cluster": rows["serial"]["runs_per_hour"] / rows["cluster"]["runs_per_hour"],
            "sgemm_gflop_per_s": [before, sgemm_gflop_per_s()]}


def describe(r: dict[str, Any]) -> str:
    modes = ", ".join(f"{m} {row['runs_per_hour']:.1f} runs/h ({row['seconds']:.0f} s for "
                      f"{row['runs']})" for m, row in r["modes"].items())
    return (f"grid slice at JOBS={r['jobs']}: {modes}; serial x{r['serial_over_cluster']:.2f} "
            f"the cluster's rate; sgemm {r['sgemm_gflop_per_s'][0]:.0f} then "
            f"{r['sgemm_gflop_per_s'][1]:.0f} GFLOP/s")
