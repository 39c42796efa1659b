"""Isolated GSAC update rate of every update path, side by side in one process, one torch
thread, on one fixed random minibatch: the reference (bench/reference_gsac.py, the plain
update: one optimiser and backward per loss), `autograd` (common.algo.gsac: one backward per
step, the fused Adam kernel), `manual` (common.algo.manual_gsac: gradients written out, no autograd)
and `compiled` (manual through torch.compile). The last three are `sac.update`'s choices.

The learners take turns, a block of updates each, for `repeats` rounds; each is timed by
wall clock and by the thread's CPU time (on a shared machine the CPU time is the steadier of
the two: it leaves out the time the process was descheduled). Figures are medians over the
rounds; a path's speedup is the median of its per-round ratios to the reference. Also reported:
page faults per update (glibc hands out fresh pages for 128 KB+ tensors whenever it has trimmed
its heap; each fault costs time), the FLOPs of one update
(torch.utils.flop_counter), the sgemm rate on the manual update's own matmul shapes (every mm /
addmm of one update, replayed back to back), the compute bound they give (FLOPs / that rate)
and the fraction of it each path reaches (bound / CPU time per update). The replay is timed in
every round beside the updates (best of 3), and the fraction is the median of the rounds'
ratios, so that a drift of the machine's speed moves both sides of it alike. A second bound
takes the rate of a 1024^3 sgemm, timed the same way (`square_bound_fraction`): square
matmuls run nearer the machine's peak than the update's 256-row shapes. A floor under the
update (`floor_seconds`: its matmuls each in cache, its Adam and Polyak steps) says how much
of the square bound an update running these matmuls could reach at most.

`python -m bench.update` prints a table and writes bench-results/update.json;
`python -m bench.update --composition` says where the compiled update's CPU goes.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import time
from pathlib import Path
from typing import Any, Callable
from unittest import mock

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode

from bench.reference_gsac import ReferenceGSACLearner
from common.algo import losses, manual_gsac
from common.algo.ensemble import disagreement
from common.algo.gru_sac import GRUSACLearner
from common.algo.gsac import GSACLearner, to_tensors
from common.algo.guidance import PerRowLambda
from common.algo.manual_gsac import ManualGradientGSACLearner
from common.algo.transitions import replay_columns
from common.config import RunConfig, preset
from common.run.builder import ensemble_modules

OUT = Path("bench-results")
LAMBDA = 0.1
UPDATES_PER_BLOCK = 10
WARMUP_UPDATES = 10
REPLAYS_PER_ROUND = 3  # the bound's matmul replays in each round (the best is taken)
SQUARE = 1024  # the side of the square sgemm of the second bound
# every way to run one update, the readable reference first (its speedup is 1 by definition)
PATHS: dict[str, Callable[[RunConfig], Any]] = {
    "reference": ReferenceGSACLearner,
    "autograd": GSACLearner,
    "manual": ManualGradientGSACLearner,
    "compiled": lambda cfg: ManualGradientGSACLearner(cfg, compiled=True),
}
RUSAGE = getattr(resource, "RUSAGE_THREAD", resource.RUSAGE_SELF)

Operands = tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...], tuple[int, ...]]


def fixed_batch(cfg: RunConfig, batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """One random minibatch with the method's replay columns."""
    rng = np.random.default_rng(seed)
    arrays = {k: rng.normal(size=(batch, *shape)).astype(np.float32)
              for k, shape in replay_columns(cfg).items()}
    arrays["terminal"] = (rng.random(batch) < 0.05).astype(np.float32)
    return to_tensors(arrays)


def method_and_batch(method: str, batch: int) -> tuple[RunConfig, dict[str, torch.Tensor]]:
    """The method's preset at minibatch size `batch`, validated, and one random minibatch."""
    cfg = preset(method)
    cfg.sac.batch_size = batch
    cfg.validate()
    return cfg, fixed_batch(cfg, batch)


class MatmulShapes(TorchDispatchMode):
    """Records the operands (shape and strides) of every mm / addmm run under it."""

    def __init__(self) -> None:
        super().__init__()
        self.operands: list[Operands] = []  # (shape, strides) of each operand

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        packet = func.overloadpacket
        if packet in (torch.ops.aten.mm, torch.ops.aten.addmm):
            a, b = (args[1], args[2]) if packet is torch.ops.aten.addmm else (args[0], args[1])
            self.operands.append((tuple(a.shape), a.stride(), tuple(b.shape), b.stride()))
        return func(*args, **(kwargs or {}))


class MatmulReplay:
    """The recorded matmuls on fresh random operands, replayed back to back as mm."""

    def __init__(self, operands: list[Operands]):
        self.pairs = [(torch.empty_strided(sa, ta).normal_(), torch.empty_strided(sb, tb).normal_())
                      for sa, ta, sb, tb in operands]
        self.flops = sum(2.0 * a.shape[0] * a.shape[1] * b.shape[1] for a, b in self.pairs)

    def best_seconds(self, repeats: int) -> float:
        """The best thread CPU seconds of `repeats` replays."""
        best = float("inf")
        for _ in range(repeats):
            start = time.thread_time()
            for a, b in self.pairs:
                torch.mm(a, b)
            best = min(best, time.thread_time() - start)
        return best


def floor_seconds(cfg: RunConfig, operands: list[Operands], repeats: int = 5) -> float:
    """A floor under one update's CPU seconds: each of its matmuls alone, repeated on operands
    in cache (the best rate MKL gives that shape here), plus its Adam steps (the fused kernel
    over each optimiser's parameters) and its Polyak step, on a fresh learner. The update does
    all of these and more (activations, losses, masks), so none that runs these matmuls is faster."""
    def best_call(step: Callable[[], Any], calls: int = 20) -> float:
        for _ in range(calls):
            step()
        best = float("inf")
        for _ in range(repeats):
            start = time.thread_time()
            for _ in range(calls):
                step()
            best = min(best, (time.thread_time() - start) / calls)
        return best

    learner = ManualGradientGSACLearner(cfg)
    steps = [lambda a=a, b=b: torch.mm(a, b) for a, b in MatmulReplay(operands).pairs]
    for optimizer in learner.optimizers.values():
        grads = [torch.full_like(p, 1e-3) for p in optimizer.params]
        steps.append(lambda o=optimizer, g=grads: o.step(g))
    steps.append(lambda: losses.polyak_update(learner.critic_target, learner.critic,
                                              cfg.sac.tau))
    return sum(best_call(step) for step in steps)


def update_flops(update: Callable[[], Any]) -> float:
    """FLOPs of one update, forward and backward, as torch's flop counter counts them."""
    counter = FlopCounterMode(display=False)
    with counter:
        update()
    return float(counter.get_total_flops())


def page_faults() -> int:
    return resource.getrusage(RUSAGE).ru_minflt


def time_block(update: Callable[[], Any], n: int) -> tuple[float, float, float]:
    """(wall seconds, thread CPU seconds, page faults) per update over `n` updates."""
    wall, cpu, faults = time.perf_counter(), time.thread_time(), page_faults()
    for _ in range(n):
        update()
    return ((time.perf_counter() - wall) / n, (time.thread_time() - cpu) / n,
            (page_faults() - faults) / n)


def measure(method: str, batch: int = 256, repeats: int = 15) -> dict[str, Any]:
    """Every update path of `method` at `batch`, interleaved; see the module docstring."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cfg, data = method_and_batch(method, batch)
        learners = {name: make(cfg) for name, make in PATHS.items()}
        updates = {name: (lambda l=learner: l.update(data, LAMBDA)) for name, learner in learners.items()}
        for update in updates.values():  # the compiled path compiles here
            for _ in range(WARMUP_UPDATES):
                update()
        # Inductor's kernels are not torch ops, so the compiled path's FLOPs are the manual one's
        flops = {name: update_flops(updates[name]) for name in PATHS if name != "compiled"}
        flops["compiled"] = flops["manual"]
        shapes = MatmulShapes()
        with shapes:
            updates["manual"]()
        replay = MatmulReplay(shapes.operands)
        replay.best_seconds(REPLAYS_PER_ROUND)  # warm
        square = MatmulReplay([((SQUARE, SQUARE), (SQUARE, 1), (SQUARE, SQUARE), (SQUARE, 1))])
        square.best_seconds(REPLAYS_PER_ROUND)

        # the bound is timed in every round, beside the updates it is held against
        rounds: dict[str, list[tuple[float, float, float]]] = {name: [] for name in updates}
        bounds: list[float] = []  # seconds per update at the sgemm rate of each round
        square_bounds: list[float] = []  # the same at the square sgemm's rate
        for _ in range(repeats):
            for name, update in updates.items():
                rounds[name].append(time_block(update, UPDATES_PER_BLOCK))
            bounds.append(flops["manual"] * replay.best_seconds(REPLAYS_PER_ROUND) / replay.flops)
            square_bounds.append(flops["manual"] * square.best_seconds(REPLAYS_PER_ROUND) / square.flops)
        floor_s = floor_seconds(cfg, shapes.operands)
    finally:
        torch.set_num_threads(threads)

    bound_s = statistics.median(bounds)
    peak = flops["manual"] / bound_s
    ref = rounds["reference"]
    rows = {}
    for name, samples in rounds.items():
        wall = statistics.median(s[0] for s in samples)
        cpu = statistics.median(s[1] for s in samples)
        rows[name] = {"ms_per_update": wall * 1e3, "updates_per_s": 1.0 / wall,
                      "cpu_ms_per_update": cpu * 1e3, "cpu_updates_per_s": 1.0 / cpu,
                      "page_faults_per_update": statistics.median(s[2] for s in samples),
                      "mflop_per_update": flops[name] / 1e6,
                      "compute_bound_fraction": statistics.median(
                          b / sample[1] for b, sample in zip(bounds, samples)),
                      "square_bound_fraction": statistics.median(
                          b / sample[1] for b, sample in zip(square_bounds, samples)),
                      "speedup": statistics.median(r[0] / f[0] for r, f in zip(ref, samples)),
                      "cpu_speedup": statistics.median(r[1] / f[1] for r, f in zip(ref, samples))}
    return {
        "method": method, "batch": batch, "threads": 1, "repeats": repeats,
        "updates_per_block": UPDATES_PER_BLOCK, "paths": rows,
        "matmuls_per_update": len(shapes.operands),
        "sgemm_gflop_per_s": peak / 1e9,
        "compute_bound_ms": bound_s * 1e3,
        "sgemm_1024_gflop_per_s": flops["manual"] / statistics.median(square_bounds) / 1e9,
        # the most of the square bound any update of this arithmetic could reach here
        "floor_ms": floor_s * 1e3,
        "floor_square_fraction": statistics.median(square_bounds) / floor_s,
    }


def interleaved_cpu_ms(steps: dict[str, Callable[[], Any]], repeats: int) -> dict[str, float]:
    """Each step warmed up (a compiled one compiles here), then blocks of each in turn for
    `repeats` rounds: the median thread-CPU ms per call, as `<name>_ms`."""
    for step in steps.values():
        for _ in range(WARMUP_UPDATES):
            step()
    rounds: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(repeats):
        for name, step in steps.items():
            rounds[name].append(time_block(step, UPDATES_PER_BLOCK)[1])
    return {f"{name}_ms": 1e3 * statistics.median(v) for name, v in rounds.items()}


def measure_per_row(batch: int = 256, repeats: int = 15) -> dict[str, Any]:
    """What per-row guidance adds to a compiled update, one torch thread: scoring the minibatch
    with the N forward models and Eq. 5 per row (`row_lambdas_ms`), and the update with a
    lambda per row against one with a single lambda_t, interleaved; CPU-time medians."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        configs = [preset(method) for method in ("bagsac", "bagsac-row")]
        for c in configs:
            c.sac.batch_size = batch
            c.validate()
        single, per_row = (ManualGradientGSACLearner(c, compiled=True) for c in configs)
        cfg = configs[1]
        data = fixed_batch(cfg, batch)
        sample = {k: v.numpy() for k, v in data.items()}
        scorer = ensemble_modules(cfg)["ensemble"]
        u = disagreement(scorer, sample)
        calibration = {"u_lo": float(np.percentile(u, 10)), "u_hi": float(np.percentile(u, 90))}
        schedule = PerRowLambda(cfg.guidance)
        rows = torch.from_numpy(schedule.row_lambdas(u, calibration))
        steps = {
            "row_lambdas": lambda: schedule.row_lambdas(disagreement(scorer, sample), calibration),
            "update_single": lambda: single.update(data, LAMBDA),
            "update_per_row": lambda: per_row.update(data, rows),
        }
        ms = interleaved_cpu_ms(steps, repeats)
    finally:
        torch.set_num_threads(threads)
    added = ms["row_lambdas_ms"] + ms["update_per_row_ms"] - ms["update_single_ms"]
    return {"batch": batch, "repeats": repeats, **ms, "added_fraction": added / ms["update_single_ms"]}


def sequence_batch(cfg: RunConfig, batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """`fixed_batch` as a recurrent method samples it: batch / L subsequences of L steps, every
    step kept."""
    L = cfg.recurrent.sequence_length
    flat = fixed_batch(cfg, batch, seed)
    out = {k: v.reshape(L, batch // L, *v.shape[1:]) for k, v in flat.items()}
    out["first"] = torch.zeros(L, batch // L)
    out["mask"] = torch.ones(L, batch // L)
    return out


def measure_recurrent(batch: int = 256, repeats: int = 15) -> dict[str, Any]:
    """GRU-SAC's update (autograd, batch transitions as batch / L subsequences) beside vanilla
    SAC's compiled update on as many transitions, interleaved, one torch thread; CPU-time
    medians."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        configs = {method: preset(method) for method in ("gru-sac", "sac")}
        for c in configs.values():
            c.sac.batch_size = batch
            c.validate()
        gru = GRUSACLearner(configs["gru-sac"])
        sac = ManualGradientGSACLearner(configs["sac"], compiled=True)
        sequences, flat = sequence_batch(configs["gru-sac"], batch), fixed_batch(configs["sac"], batch)
        steps = {"gru_sac": lambda: gru.update(sequences), "sac": lambda: sac.update(flat, 0.0)}
        ms = interleaved_cpu_ms(steps, repeats)
    finally:
        torch.set_num_threads(threads)
    return {"batch": batch, "sequence_length": configs["gru-sac"].recurrent.sequence_length,
            "repeats": repeats, **ms, "ratio": ms["gru_sac_ms"] / ms["sac_ms"]}


def print_table(results: list[dict[str, Any]]) -> None:
    print("| method | path | ms/update | updates/s | vs reference | CPU ms/update | page faults "
          "| MFLOP | of compute bound |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in results:
        for path, row in r["paths"].items():
            print(f"| {r['method']} | {path} | {row['ms_per_update']:.2f} | {row['updates_per_s']:.0f} | "
                  f"x{row['speedup']:.2f} | {row['cpu_ms_per_update']:.2f} | "
                  f"{row['page_faults_per_update']:.0f} | {row['mflop_per_update']:.0f} | "
                  f"{row['compute_bound_fraction']:.0%} |")
    for r in results:
        print(f"{r['method']}: sgemm on the manual update's {r['matmuls_per_update']} matmul shapes "
              f"{r['sgemm_gflop_per_s']:.0f} GFLOP/s -> compute bound {r['compute_bound_ms']:.2f} ms; "
              f"a 1024^3 sgemm {r['sgemm_1024_gflop_per_s']:.0f} GFLOP/s; floor (each matmul in "
              f"cache, Adam, Polyak) {r['floor_ms']:.2f} ms = {r['floor_square_fraction']:.0%} "
              f"of the square bound at most")


def composition(method: str = "bagsac", batch: int = 256, updates: int = 50) -> dict[str, float]:
    """Where the compiled update's CPU goes, ms per update under torch.profiler: the matmuls
    (MKL through aten::mm / addmm), Inductor's fused kernels, and the rest (the graph's wrapper,
    allocation, the noise draws). The graph is built with a Python wrapper and kernel
    profiling, so that the profiler sees each kernel (the C++ wrapper hides them)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cfg, data = method_and_batch(method, batch)
        with mock.patch.object(manual_gsac, "COMPILE_OPTIONS", {"cpp.enable_kernel_profile": True}):
            learner = ManualGradientGSACLearner(cfg, compiled=True)
        for _ in range(WARMUP_UPDATES):
            learner.update(data, LAMBDA)
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(updates):
                learner.update(data, LAMBDA)
    finally:
        torch.set_num_threads(threads)
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    matmuls = sum(e.self_cpu_time_total for e in events if e.key in ("aten::mm", "aten::addmm"))
    kernels = sum(e.self_cpu_time_total for e in events if e.key.startswith("graph_"))
    per = 1e-3 / updates  # profiler times are in us
    return {"total_ms": total * per, "matmul_ms": matmuls * per, "fused_kernels_ms": kernels * per,
            "rest_ms": (total - matmuls - kernels) * per}


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.update", description=__doc__)
    parser.add_argument("--composition", action="store_true",
                        help="instead: where the compiled update's CPU goes (torch.profiler)")
    parser.add_argument("--methods", nargs="+", default=["bagsac", "sac"])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    if args.composition:
        for method in args.methods:
            c = composition(method, args.batch)
            print(f"{method}: compiled update {c['total_ms']:.2f} ms under the profiler: matmuls "
                  f"{c['matmul_ms']:.2f} ({c['matmul_ms'] / c['total_ms']:.0%}), fused kernels "
                  f"{c['fused_kernels_ms']:.2f}, the rest {c['rest_ms']:.2f}")
        return
    results = [measure(m, args.batch, args.repeats) for m in args.methods]
    print_table(results)
    OUT.mkdir(exist_ok=True)
    (OUT / "update.json").write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
