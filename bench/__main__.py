"""`make bench`: every speed figure of docs/performance.md, side by side in one run on this machine.

1. `sim`: env steps/s of stock highway-env, the numpy and the compiled accelerated simulator,
   and EnvPool as a peer where `make bench-peer` installed it (bench/sim.py); `actor`: an
   actor's CPU per env step, the env against its own path (bench/actor_path.py); `eval`: the CPU of
   one evaluation, episodes one at a time against batched (bench/evaluation.py);
2. `update`: the isolated GSAC update rate of every update path, beside its compute bound
   (bench/update.py); `variants`: what per-row guidance adds to an update (scoring the
   minibatch) and GRU-SAC's update beside SAC's; `ensemble`: the ensemble's CPU per transition
   against its compute bound (bench/ensemble.py); `neighbour`: the compiled update's CPU time
   with the other core idle, spinning or in sgemm (bench/neighbour.py); `checkpoint`: writing
   and reading a checkpoint of a 50K replay;
   `replay`: a minibatch out of a full 50K replay, whole-row store against column arrays
   (bench/replay.py);
3. `throughput`, per env: the cost of an env step, an update and an ensemble step in isolation,
   timed before and after the runs, and the limit the lesser of each sets on this machine's
   cores; training throughput of the serial trainer (before and after the clusters; the
   ratios are to their mean) and of the cluster with 1 and 2 actors, each process's CPU share
   and CPU per env step, the learner thread's CPU per update (the update, the replay sample,
   the rest) and what it waited for, and the fraction of the limit reached (bench/costs.py,
   bench/throughput.py); every run with `--update` (default compiled, as the paper-protocol
   command);
4. `grid` (not in the default set: about 30 minutes): runs per hour of a paper-protocol grid
   slice swept with JOBS=2, serial against cluster (bench/grid_rate.py); `tensorboard`: a
   step record's cost with and without event files (bench/tensorboard_cost.py).

Writes bench-results/bench.json and bench-results/bench.png. Run nothing else meanwhile: the
ratios are only meaningful on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import time

from bench import (
    actor_path,
    checkpoint,
    costs,
    ensemble,
    evaluation,
    grid_rate,
    neighbour,
    replay,
    sim,
    tensorboard_cost,
    throughput,
    update,
)
from bench.throughput import OUT, Setting
from common.config import UPDATE_MODES
from common.run.procstat import usable_cpus

ENVS = ("highway-v0", "highway-fast-v0")


def machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        model = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo")
                     if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{model}, {usable_cpus()} CPUs, Python {platform.python_version()}"


def bench_sim(args: argparse.Namespace) -> dict:
    rows = {}
    for env_id in ENVS:
        rows[env_id] = r = sim.compare(env_id, args.sim_steps, rounds=2,
                                       stock_steps=args.stock_steps)
        print(f"  sim {sim.describe(r)}", flush=True)
    return rows


def per_env(label: str, module) -> dict:
    """`module.measure(env_id)` on every env, each row printed by `module.describe`."""
    rows = {}
    for env_id in ENVS:
        rows[env_id] = r = module.measure(env_id)
        print(f"  {label} {module.describe(r)}", flush=True)
    return rows


def bench_actor(args: argparse.Namespace) -> dict:
    return per_env("actor", actor_path)


def bench_eval(args: argparse.Namespace) -> dict:
    return per_env("eval", evaluation)


def bench_update(args: argparse.Namespace) -> dict:
    rows = {}
    for method in ("bagsac", "sac"):
        rows[method] = r = update.measure(method, batch=256)
        paths = "  ".join(f"{name} {row['updates_per_s']:6.1f}/s (x{row['speedup']:.2f})"
                          for name, row in r["paths"].items())
        print(f"  update {method:7s} {paths}; compute bound {1e3 / r['compute_bound_ms']:6.1f}/s "
              f"({r['sgemm_gflop_per_s']:.0f} GFLOP/s sgemm), compiled at "
              f"{r['paths']['compiled']['compute_bound_fraction']:.0%} of it; "
              f"{r['paths']['compiled']['square_bound_fraction']:.0%} of the bound at a 1024^3 "
              f"sgemm's {r['sgemm_1024_gflop_per_s']:.0f} GFLOP/s, where its matmuls in cache "
              f"with its Adam and Polyak steps alone reach {r['floor_square_fraction']:.0%}",
              flush=True)
    return rows


def bench_variants(args: argparse.Namespace) -> dict:
    rows = {"per_row": update.measure_per_row(batch=256)}
    r = rows["per_row"]
    print(f"  per-row guidance: scoring a minibatch {r['row_lambdas_ms']:.2f} ms, compiled update "
          f"{r['update_per_row_ms']:.2f} ms with a lambda per row against {r['update_single_ms']:.2f}"
          f" ms with one: +{r['added_fraction']:.0%} per update", flush=True)
    rows["gru_sac"] = r = update.measure_recurrent(batch=256)
    print(f"  gru-sac update (autograd, {256 // r['sequence_length']} x {r['sequence_length']} "
          f"steps): {r['gru_sac_ms']:.2f} ms CPU, x{r['ratio']:.1f} sac's compiled update "
          f"({r['sac_ms']:.2f} ms)", flush=True)
    return rows


def bench_ensemble(args: argparse.Namespace) -> dict:
    r = ensemble.measure()
    print(f"  ensemble: {r['cpu_ms_per_transition']:.2f} ms CPU per transition (scoring and one "
          f"training step), {r['mflop_per_transition']:.1f} MFLOP, {r['matmul_share']:.0%} in "
          f"matmuls; its matmul shapes at {r['matmul_gflop_per_s']:.0f} GFLOP/s give a bound of "
          f"{r['compute_bound_ms']:.2f} ms: {r['of_bound']:.0%} of it", flush=True)
    return r


def bench_neighbour(args: argparse.Namespace) -> dict | None:
    r = neighbour.measure()
    print(f"  neighbour: {neighbour.describe(r)}", flush=True)
    return r


def bench_checkpoint(args: argparse.Namespace) -> dict:
    result = checkpoint.measure()
    print(f"  checkpoint of a {result['rows']}-row replay: {result['megabytes']:.0f} MB written in "
          f"{result['write_s']:.2f} s, read in {result['read_s']:.2f} s", flush=True)
    return result


def bench_replay(args: argparse.Namespace) -> dict:
    result = replay.measure()
    print(f"  replay: a {result['batch']}-row minibatch of a {result['rows']}-row replay, caches "
          f"cold, in {result['row_store_us']:.0f} us (column arrays {result['column_arrays_us']:.0f}"
          f" us, x{result['speedup']:.2f})", flush=True)
    return result


def _costs_line(cost: dict[str, float]) -> str:
    return (f"env step {cost['env_step_s'] * 1e3:.2f} ms, update {cost['update_s'] * 1e3:.2f} ms, "
            f"ensemble {cost['ensemble_step_s'] * 1e3:.2f} ms")


def bench_throughput(args: argparse.Namespace) -> dict:
    rows = {}
    cpus = usable_cpus()
    for i, env_id in enumerate(ENVS):
        setting = Setting(args.method, args.level, env_id, args.steps, args.update)
        cfg = throughput.bench_config(setting, "costs")
        # the isolated costs are timed before and after the runs, and the limit takes each
        # part's lesser time: a slow minute in one of the two does not move it
        before = costs.measure_costs(cfg)
        print(f"  {env_id}: before the runs, " + _costs_line(before), flush=True)
        first_serial = throughput.run_serial(setting)
        print(f"    serial {first_serial['env_steps_per_s']:.1f} env steps/s", flush=True)
        clusters = {actors: throughput.run_cluster(setting, actors, args.port + 10 * i + actors)
                    for actors in (1, 2)}
        # serial again after the clusters: the ratios are to the mean of the two serial runs,
        # so that a drift of the machine's speed over the minutes between them cancels
        second = throughput.run_serial(setting, repeat=1)["env_steps_per_s"]
        after = costs.measure_costs(cfg)
        cost = costs.least(before, after)
        ceiling, bound_by = costs.limit(cost, cfg.train.updates_per_step, cpus)
        row = {"costs": cost, "costs_before_after": [before, after],
               "limit_env_steps_per_s": ceiling, "limit_set_by": bound_by, "cpus": cpus,
               "serial": first_serial}
        row["serial"]["runs_env_steps_per_s"] = [first_serial["env_steps_per_s"], second]
        row["serial"]["env_steps_per_s"] = (first_serial["env_steps_per_s"] + second) / 2
        print(f"    serial again {second:.1f} env steps/s; the mean of the two, "
              f"{row['serial']['env_steps_per_s']:.1f}, is the ratios' base; after the runs, "
              + _costs_line(after) + f"; the lesser of each -> limit {ceiling:.1f} env steps/s "
              f"({bound_by})", flush=True)
        for actors, result in clusters.items():
            result["x_serial"] = result["env_steps_per_s"] / row["serial"]["env_steps_per_s"]
            result["fraction_of_limit"] = result["env_steps_per_s"] / ceiling
            shares = result["cpu"]["processes"] if result["cpu"] else {}
            # each process's CPU per env step, to hold against the isolated costs above
            result["cpu_ms_per_env_step"] = {n: 1e3 * p["share"] / result["env_steps_per_s"]
                                             for n, p in shares.items()}
            row[f"cluster-{actors}"] = result
            print(f"    cluster, {actors} actor(s): {result['env_steps_per_s']:.1f} env steps/s "
                  f"({result['x_serial']:.2f}x serial, {result['fraction_of_limit']:.0%} of the "
                  f"limit); CPU shares " + ", ".join(f"{n} {p['share']:.2f}" for n, p in shares.items())
                  + "; CPU ms per env step " + ", ".join(
                      f"{n} {ms:.2f}" for n, ms in result["cpu_ms_per_env_step"].items()),
                  flush=True)
            learner = result["learner_cpu_ms_per_update"] or {}
            print("      learner thread, CPU ms per update: " + ", ".join(
                f"{part} {ms:.2f}" for part, ms in learner.items()) + "; waited (s): " + ", ".join(
                f"{why} {s:.1f}" for why, s in result["learner_waits_s"].items()), flush=True)
        rows[env_id] = row
    return rows


def bench_grid(args: argparse.Namespace) -> dict:
    r = grid_rate.measure(jobs=2)
    print(f"  {grid_rate.describe(r)}", flush=True)
    return r


def bench_tensorboard(args: argparse.Namespace) -> dict:
    r = tensorboard_cost.measure()
    print(f"  tensorboard: {tensorboard_cost.describe(r)}", flush=True)
    return r


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", default="sim,actor,eval,update,neighbour,checkpoint,replay,throughput",
                        help="comma-separated sections to run")
    parser.add_argument("--method", default="bagsac")
    parser.add_argument("--level", default="moderate")
    parser.add_argument("--steps", type=int, default=5000, help="env steps of each throughput run")
    parser.add_argument("--sim-steps", type=int, default=3000,
                        help="env steps of each accelerated and peer sim measurement")
    parser.add_argument("--stock-steps", type=int, default=300,
                        help="env steps of each stock highway-env measurement")
    parser.add_argument("--port", type=int, default=7547)
    parser.add_argument("--update", default="compiled", choices=UPDATE_MODES,
                        help="sac.update of the throughput runs, serial and cluster alike")
    args = parser.parse_args()
    OUT.mkdir(exist_ok=True)
    shutil.rmtree(OUT / "runs", ignore_errors=True)  # every bench run starts its runs afresh
    sections = {"sim": bench_sim, "actor": bench_actor, "eval": bench_eval, "update": bench_update,
                "variants": bench_variants, "ensemble": bench_ensemble, "neighbour": bench_neighbour,
                "checkpoint": bench_checkpoint,
                "replay": bench_replay, "throughput": bench_throughput, "grid": bench_grid,
                "tensorboard": bench_tensorboard}
    chosen = [s.strip() for s in args.only.split(",")]
    unknown = set(chosen) - set(sections)
    if unknown:
        parser.error(f"--only: unknown sections {sorted(unknown)}; choose from {sorted(sections)}")
    result = {"machine": machine(), "args": vars(args), "load_at_start": os.getloadavg()[0]}
    print(f"bench on {result['machine']} (load average {result['load_at_start']:.2f})", flush=True)
    t0 = time.monotonic()
    for name in chosen:
        result[name] = sections[name](args)
    result["seconds"] = time.monotonic() - t0
    (OUT / "bench.json").write_text(json.dumps(result, indent=2) + "\n")
    from bench.chart import draw
    draw(result, OUT / "bench.png")
    print(f"\n{result['seconds']:.0f} s; written to {OUT / 'bench.json'} and {OUT / 'bench.png'}")


if __name__ == "__main__":
    main()
