"""What a busy second core costs the update on the first: the compiled bagsac update's thread
CPU time, pinned to one CPU, while the other CPU is idle, spins an integer loop, or runs
single-thread sgemm (the kind of work the ensemble and the actors do beside the learner).

In a cluster the learner has a core to itself, yet its update takes more CPU than in the
isolated bench. On a machine whose two CPUs share one physical core (SMT siblings, common for
cloud vCPUs) or its memory bandwidth, work on the neighbour slows the update down; this
measures by how much. The conditions take turns, a block of updates each, for `repeats`
rounds; figures are medians of thread CPU ms per update.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import statistics
from typing import Any

import torch

from bench.update import LAMBDA, UPDATES_PER_BLOCK, WARMUP_UPDATES, method_and_batch, time_block
from common.algo.manual_gsac import ManualGradientGSACLearner

CONDITIONS = ("idle", "integer loop", "sgemm")
READY_TIMEOUT_S = 120.0


def _spin(cpu: int, ready) -> None:
    os.sched_setaffinity(0, {cpu})
    ready.set()
    x = 0
    while True:
        x = (x * 1103515245 + 12345) & 0x7FFFFFFF


def _sgemm(cpu: int, ready) -> None:
    os.sched_setaffinity(0, {cpu})
    torch.set_num_threads(1)
    a, b = torch.randn(512, 512), torch.randn(512, 512)
    ready.set()
    while True:
        torch.mm(a, b)


def measure(repeats: int = 15, batch: int = 256) -> dict[str, Any] | None:
    """Median CPU ms per compiled update under each neighbour condition, or None on one CPU."""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return None
    own, neighbour = cpus[0], cpus[1]
    threads = torch.get_num_threads()
    context = mp.get_context("spawn")
    ready = {name: context.Event() for name in CONDITIONS[1:]}
    workers = {"integer loop": context.Process(target=_spin, args=(neighbour, ready["integer loop"]),
                                               daemon=True),
               "sgemm": context.Process(target=_sgemm, args=(neighbour, ready["sgemm"]),
                                        daemon=True)}
    try:
        os.sched_setaffinity(0, {own})
        torch.set_num_threads(1)
        cfg, data = method_and_batch("bagsac", batch)
        learner = ManualGradientGSACLearner(cfg, compiled=True)
        update = lambda: learner.update(data, LAMBDA)  # noqa: E731
        for _ in range(WARMUP_UPDATES):
            update()
        for name, worker in workers.items():  # each stopped once it is in its loop
            worker.start()
            if not ready[name].wait(READY_TIMEOUT_S):
                raise RuntimeError(f"bench.neighbour: the {name} worker did not start")
            os.kill(worker.pid, signal.SIGSTOP)
        rounds: dict[str, list[float]] = {c: [] for c in CONDITIONS}
        for _ in range(repeats):
            for condition in CONDITIONS:
                worker = workers.get(condition)
                if worker is not None:
                    os.kill(worker.pid, signal.SIGCONT)
                rounds[condition].append(time_block(update, UPDATES_PER_BLOCK)[1])
                if worker is not None:
                    os.kill(worker.pid, signal.SIGSTOP)
    finally:
        for worker in workers.values():
            if worker.pid is not None:
                worker.kill()
                worker.join()
        os.sched_setaffinity(0, set(cpus))
        torch.set_num_threads(threads)
    ms = {c: 1e3 * statistics.median(v) for c, v in rounds.items()}
    return {"cpus": [own, neighbour], "repeats": repeats, "cpu_ms_per_update": ms,
            "slowdown": {c: ms[c] / ms["idle"] for c in CONDITIONS}}


def describe(r: dict[str, Any] | None) -> str:
    if r is None:
        return "one CPU: no neighbour to measure"
    ms, slow = r["cpu_ms_per_update"], r["slowdown"]
    return (f"compiled bagsac update on CPU {r['cpus'][0]}, CPU ms while CPU {r['cpus'][1]} is "
            + ", ".join(f"{c} {ms[c]:.2f} (x{slow[c]:.2f})" for c in CONDITIONS))
