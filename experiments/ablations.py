"""The report's ablation tables (experiments.report): one row group per value of a swept config
field, on the ablation grid's seeds, beside the paper's rows where it has the table, and each
ablation's intervals."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from common.config import RunConfig, preset
from common.env.spec import dims as env_dims
from experiments import paper
from experiments.grids import CLAIMS_METHODS, GUIDED_CLAIMS, PAPER_SEEDS
from experiments.runs import ACTIVE_MARGIN, Run
from experiments.tables import (
    NA,
    NA_CELL,
    Cell,
    Index,
    Table,
    activity_cell,
    compared,
    fmt,
    mean_last,
    num,
    percent,
    score_cell,
    seed_stats,
    significant,
    stats_table,
)


def ensemble_params(cfg: RunConfig) -> int:
    e = cfg.ensemble
    widths = env_dims(cfg)
    dims = [widths.history + widths.action] + [e.hidden_size] * e.num_layers + [widths.state]
    return e.num_members * sum(a * b + b for a, b in zip(dims[:-1], dims[1:]))


Extra = Callable[[list[Run], Any], Cell]


def ablation_variant(method: str, dotted: str, value) -> tuple:
    """The run variant of `dotted` = `value`: () where that is the preset's own value."""
    section, name = dotted.split(".")
    base = getattr(getattr(preset(method), section), name)
    return () if value == base else ((dotted, value),)


def ablation_label(method: str, dotted: str, value) -> str:
    return str(value) + (" (default)" if ablation_variant(method, dotted, value) == () else "")


def ablation_table(title: str, ix: Index, method: str, level: str, dotted: str, values,
                   extra: dict[str, Extra] | None = None,
                   published: Callable[[Any], list[Cell]] | None = None, note: str = "") -> Table:
    """One row group per value of `dotted`, on the ablation grid's seeds (PAPER_SEEDS) so every
    row stands on the same seeds: last-5 avg, std, seeds, then `extra` columns;
    `published(value)` gives the paper's cells for the same columns (None: no such table)."""
    extra = extra or {}
    rows = []
    for v in values:
        runs = ix.get(method, level, ablation_variant(method, dotted, v), PAPER_SEEDS)
        mean = seed_stats(runs)[0]
        std = runs[0].within_std if len(runs) == 1 else seed_stats(runs)[1]
        ours = [num(mean), num(std), Cell(str(len(runs)) if runs else NA)] + \
            [f(runs, v) for f in extra.values()]
        label = [ablation_label(method, dotted, v)]
        if published:
            theirs = published(v)
            rows += compared(label, ours, theirs + [NA_CELL] * (len(ours) - len(theirs)))
        else:
            rows.append(label + ["ours"] + [c.text for c in ours])
    return Table(f"{title} ({method}, {level})", [dotted, "source", "last-5 avg", "std", "seeds",
                                                 *extra], rows, note)


def ablation_intervals(title: str, ix: Index, method: str, level: str, dotted: str,
                       values) -> Table:
    """The intervals of an ablation's rows (`stats_table`), in the values' order."""
    name = title.removeprefix("Ablation: ")
    return stats_table(f"Intervals: {name} ({method}, {level})", dotted,
                       ablation_groups(ix, method, level, dotted, values), by_mean=False)


def ablation_groups(ix: Index, method: str, level: str, dotted: str, values) -> dict[str, list[Run]]:
    """Each value's label and its runs on the ablation grid's seeds, in the values' order."""
    return {ablation_label(method, dotted, v):
            ix.get(method, level, ablation_variant(method, dotted, v), PAPER_SEEDS)
            for v in values}


PER_SEED_NOTE = (
    "Each run, from its committed trace after the warmup: the share of steps "
    "with lambda_t > lambda_min + 0.01 (active) and with lambda_t >= lambda_max - 0.01 (at "
    "lambda_max), lambda_t's mean, the median u_t; u_lo and u_hi: the warmup's calibration "
    "(Eq. 5). Collisions: over the last-5 evaluations.")


def per_seed_table(title: str, label: str, groups: dict[str, list[Run]],
                   row_lambdas: bool = False) -> Table:
    """One row per run of each group: its score, crashes and guidance after the warmup;
    `row_lambdas`: with per-row guidance's mean lambda_i beside lambda_t."""
    rows = []
    for name, runs in groups.items():
        for r in runs:
            a = after_warmup(r)
            guidance = ([fmt(100 * a.active, 1, "%"), fmt(100 * a.at_max, 1, "%"),
                         fmt(a.mean_lambda, 3)] + ([fmt(a.mean_lambda_rows, 3)] * row_lambdas)
                        + [significant(a.median_u), significant(a.u_lo), significant(a.u_hi)]
                        if a else [NA] * (6 + row_lambdas))
            rows.append([name, f"s{r.seed}", fmt(r.score), fmt(r.within_std),
                         fmt(percent(mean_last([r], "collision_rate")), 1, "%"),
                         fmt(max(e["mean_return"] for e in r.evals) if r.evals else None),
                         *guidance])
    return Table(title, [label, "seed", "last-5 avg", "last-5 std", "collisions", "best eval",
                         "lambda active", "at lambda_max", "mean lambda_t"]
                 + ["mean lambda_i"] * row_lambdas + ["median u_t", "u_lo", "u_hi"], rows,
                 PER_SEED_NOTE + (" Mean lambda_i: per-row guidance's minibatch means of "
                                  "lambda_i, averaged after the warmup." if row_lambdas else ""))


def ablation_per_seed(title: str, ix: Index, method: str, level: str, dotted: str,
                      values) -> Table:
    """The per-seed rows of an ablation over `dotted`, in the values' order."""
    name = title.removeprefix("Ablation: ")
    return per_seed_table(f"Per seed: {name} ({method}, {level})", dotted,
                          ablation_groups(ix, method, level, dotted, values))


def ablation_builders(ix: Index) -> list[Callable[[], Table]]:
    def params(runs, v):
        return Cell(f"+{ensemble_params(runs[0].cfg) / 1000:.0f}K" if runs else NA)

    def against_one_member(seconds: Callable[[list[Run]], float | None]) -> Extra:
        def cell(runs, v):
            mine = seconds(runs)
            one = seconds(ix.get("bagsac", "moderate", (("ensemble.num_members", 1),), PAPER_SEEDS))
            if mine is None:
                return NA_CELL
            return Cell(f"{mine:.0f} s" + (f" ({mine / one:.2f}x N=1)" if one else ""))
        return cell

    def best(runs, v):
        return num(max(e["mean_return"] for r in runs for e in r.evals) if runs else None)

    def active(runs, v):
        return Cell(activity_cell(runs))

    def mean_lambda(runs, v):
        return num(mean_lambda_after_warmup(runs), 3)

    def input_dim(runs, v):
        return Cell(str(25 * int(v)))

    def paper_ensemble(n):
        avg, kparams, time = paper.ABLATION_ENSEMBLE[n]
        return [num(avg), NA_CELL, NA_CELL, Cell(f"+{kparams}K"), Cell(f"{time:.2f}x N=1")]

    def paper_history(k):
        avg, dim = paper.ABLATION_HISTORY[k]
        return [num(avg), NA_CELL, NA_CELL, Cell(str(dim))]

    def paper_warmup(w):
        avg, std, top = paper.ABLATION_WARMUP[w]
        return [num(avg), num(std), NA_CELL, num(top)]

    modes = (("none (vanilla SAC)", "sac"), ("fixed (lambda=0.1)", "gsac"),
             ("threshold", "threshold"), ("adaptive (bagsac)", "bagsac"))

    def mode_table():
        rows = []
        for label, m in modes:
            runs = ix.get(m, "moderate", (), PAPER_SEEDS)
            std = runs[0].within_std if len(runs) == 1 else seed_stats(runs)[1]
            avg, paper_std = paper.ABLATION_MODE[m]
            rows += compared([label], [num(seed_stats(runs)[0]), num(std),
                                       Cell(str(len(runs)) if runs else NA)],
                             [num(avg), num(paper_std), NA_CELL])
        return Table("Ablation: guidance mode (moderate)",
                     ["mode", "source", "last-5 avg", "std", "seeds"], rows,
                     "Paper: Table tab:ablation_mode.")

    def mode_intervals():
        return stats_table("Intervals: guidance mode (moderate)", "mode",
                           {label: ix.get(m, "moderate", (), PAPER_SEEDS) for label, m in modes},
                           by_mean=False)

    markov = (("pomdp.mean_burst_length", 5.0), ("pomdp.occlusion_mode", "markov"))
    occluded = ("bagsac", "bagsac-state", "linear")

    def occlusion_table():
        rows = [[m, *[score_cell(ix.get(m, "severe", v, PAPER_SEEDS)).text for v in ((), markov)],
                 *[activity_cell(ix.get(m, "severe", v, PAPER_SEEDS)) for v in ((), markov)]]
                for m in occluded]
        return Table("Ablation: i.i.d. vs Markov occlusion (severe, mean burst 5 steps)",
                     ["method", "iid last-5", "markov last-5", "iid lambda-active steps",
                      "markov lambda-active steps"], rows, no_paper)

    def occlusion_groups() -> dict[str, list[Run]]:
        return {f"{m} ({name})": ix.get(m, "severe", v, PAPER_SEEDS)
                for m in occluded for name, v in (("iid", ()), ("markov", markov))}

    def occlusion_intervals():
        return stats_table("Intervals: i.i.d. vs Markov occlusion (severe)", "method (occlusion)",
                           occlusion_groups(), by_mean=False)

    def occlusion_per_seed():
        return per_seed_table("Per seed: i.i.d. vs Markov occlusion (severe)",
                              "method (occlusion)", occlusion_groups())

    no_paper = "The paper has no such ablation."
    warmup_note = ("Paper: Table tab:ablation_warmup, seed 42, runs separate from its multi-seed "
                   "table (its W=800 row is not its s42 bagsac score); here W=800 is the main "
                   "bagsac run at the same seeds.")
    # title, level, field, values, extra columns, the paper's cells, note
    swept = (
        ("Ablation: ensemble size", "moderate", "ensemble.num_members", (1, 3, 5, 7),
         {"params": params, "train time": against_one_member(_wall),
          "ensemble CPU": against_one_member(_ensemble_cpu)}, paper_ensemble,
         "Paper: Table tab:ablation_ensemble (no std or seed count given). In the cluster the "
         "ensemble runs beside the learner, so its CPU, not the train time, shows what N costs."),
        ("Ablation: history length", "moderate", "pomdp.history_length", (1, 2, 3, 5),
         {"input dim": input_dim}, paper_history,
         "Paper: Table tab:ablation_history (no std or seed count given)."),
        ("Ablation: warmup", "severe", "guidance.warmup_steps", (800, 2000, 3000, 5000),
         {"best eval": best}, paper_warmup, warmup_note),
        ("Ablation: lambda_max", "severe", "guidance.lambda_max", (0.1, 0.25, 0.5, 1.0),
         None, None, no_paper),
    )
    builders: list[Callable[[], Table]] = []
    for title, level, dotted, values, extra, published, note in swept:
        extra = {**(extra or {}), "lambda-active steps": active, "mean lambda_t": mean_lambda}
        builders += [
            lambda a=(title, ix, "bagsac", level, dotted, values, extra, published, note):
                ablation_table(*a),
            lambda a=(title, ix, "bagsac", level, dotted, values): ablation_intervals(*a),
            lambda a=(title, ix, "bagsac", level, dotted, values): ablation_per_seed(*a)]
    return builders + [mode_table, mode_intervals, occlusion_table, occlusion_intervals,
                       occlusion_per_seed]


def claims_per_seed(ix: Index) -> Table:
    """The claims grid's guided runs, blackout then severe, one row per seed, with per-row
    guidance's mean lambda_i beside lambda_t."""
    return per_seed_table("Per seed: the guided methods at blackout and severe", "method (level)",
                          {f"{m} ({lv})": ix.get(m, lv, (), PAPER_SEEDS)
                           for lv in ("blackout", "severe") for m in GUIDED_CLAIMS}, row_lambdas=True)


def claims_intervals(ix: Index, level: str) -> Table:
    """Every method of the claims grid at `level`, on the grid's seeds alone (severe's main
    methods have two more), and SAC with the K = 3 window, with intervals (`stats_table`)."""
    groups = {m: ix.get(m, level, (), PAPER_SEEDS) for m in CLAIMS_METHODS}
    groups["sac K=3"] = ix.get("sac", level, (("pomdp.history_length", 3),), PAPER_SEEDS)
    return stats_table(f"Intervals: the claims grid ({level}, seeds 42, 123, 7)", "method", groups)


@dataclass(frozen=True)
class AfterWarmup:
    """One run's guidance over its committed trace after the warmup."""

    active: float  # share of steps with lambda_t > lambda_min + ACTIVE_MARGIN
    at_max: float  # share with lambda_t >= lambda_max - ACTIVE_MARGIN
    mean_lambda: float
    median_u: float | None
    u_lo: float | None  # the warmup's calibration (Eq. 5); None where the mode has none
    u_hi: float | None
    mean_lambda_rows: float | None  # per-row guidance: the mean of its minibatches' mean lambda_i


def after_warmup(run: Run) -> AfterWarmup | None:
    """The run's lambda_t and u_t after its warmup (None: no lambda_t recorded after it)."""
    g = run.cfg.guidance

    def after(name: str) -> np.ndarray:
        trace = run.column(name)
        return trace[trace[:, 0] > g.warmup_steps, 1]

    def calibrated(name: str) -> float | None:
        trace = run.column(name)
        return float(trace[-1, 1]) if len(trace) else None

    lam, u, rows = after("lambda"), after("u"), after("lambda_rows_mean")
    if not lam.size:
        return None
    return AfterWarmup(float(np.mean(lam > g.lambda_min + ACTIVE_MARGIN)),
                       float(np.mean(lam >= g.lambda_max - ACTIVE_MARGIN)), float(lam.mean()),
                       float(np.median(u)) if u.size else None,
                       calibrated("u_lo"), calibrated("u_hi"),
                       float(rows.mean()) if rows.size else None)


def mean_lambda_after_warmup(runs: list[Run]) -> float | None:
    """lambda_t's mean over each run's trace after its warmup, mean over seeds."""
    means = [a.mean_lambda for r in runs if (a := after_warmup(r))]
    return float(np.mean(means)) if means else None


def _wall(runs: list[Run]) -> float | None:
    walls = [r.summary.get("train_seconds") for r in runs if r.summary.get("train_seconds")]
    return float(np.mean(walls)) if walls else None


def _ensemble_cpu(runs: list[Run]) -> float | None:
    """The ensemble service's CPU seconds over the run, mean over seeds (cluster runs only)."""
    cpu = [p["ensemble-0"]["cpu_s"] for r in runs
           if "ensemble-0" in (p := r.summary.get("cpu", {}).get("processes", {}))]
    return float(np.mean(cpu)) if cpu else None
