"""`python -m experiments.report [--runs-dir runs | --results results] [--out DIR]`: the paper's
tables and plots, ours beside the paper's published numbers (experiments.paper).

The runs are read by experiments.runs, which takes full run directories (runs/, serial or
cluster) and their compact exports (results/, experiments.export) alike; `--results DIR` is
the same as `--runs-dir DIR` and writes to DIR/report by default. Runs are grouped by setting
(env, total steps, evaluation protocol) and, within it, by method, level and variant (the
config fields that differ from the method's preset). Failed runs (summary `status: failed`)
and unfinished ones (no summary.json; `--partial` keeps those) are left out and listed.

Tables are printed as Markdown, written to report.md and one CSV each, and list the runs they
came from. Where the paper has the table, each row comes three times: `ours`, `paper`, and `Δ`
(ours minus paper, in the cell's units; percentage points for rates) where both have a
number. A cell with no number says `n/a`. Plots are PNGs; panels without data are left out.

Definitions: a run's score is the mean of its last 5 evaluations' mean returns ("last-5");
its within-run std is the (population) std of those 5 values; across seeds, mean and
population std of the per-seed scores (the paper's Table tab:multiseed matches population std),
CV = std / mean. Collision rate, speed and jerk are means over the same last 5 evaluations.
Steps with lambda > lambda_min + 0.01: see experiments.runs (exact for serial runs, scaled for
cluster runs).
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from common.config import RunConfig, preset
from common.env.spec import dims as env_dims
from experiments import paper
from experiments.grids import ALL_METHODS, CLAIMS_METHODS, PAPER_LEVELS, PAPER_SEEDS
from experiments.runs import LAST_N, LambdaActivity, Run, scan
from experiments.stats import cell_stats, ranking_note

NA = "n/a"


# ----------------------------------------------------------------------------- tables


@dataclass(frozen=True)
class Cell:
    """A table cell: its text, and the number a Δ is taken of (None: no Δ for this cell)."""

    text: str
    value: float | None = None


NA_CELL = Cell(NA)


@dataclass
class Table:
    title: str
    header: list[str]
    rows: list[list[str]]
    note: str = ""
    runs: list[str] = field(default_factory=list)  # ids of the runs the cells came from

    def markdown(self) -> str:
        lines = [f"### {self.title}", ""]
        if self.note:
            lines += [self.note, ""]
        lines.append("| " + " | ".join(self.header) + " |")
        lines.append("|" + "---|" * len(self.header))
        lines += ["| " + " | ".join(row) + " |" for row in self.rows]
        lines += ["", f"Runs ({len(self.runs)}): {', '.join(self.runs) if self.runs else 'none'}"]
        return "\n".join(lines) + "\n"

    def write_csv(self, path: Path) -> None:
        with path.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(self.header)
            writer.writerows(self.rows)


def fmt(x: float | None, digits: int = 1, suffix: str = "") -> str:
    return NA if x is None or not np.isfinite(x) else f"{x:.{digits}f}{suffix}"


def num(x: float | None, digits: int = 1, suffix: str = "") -> Cell:
    """A number's cell; its value takes part in Δ."""
    return Cell(fmt(x, digits, suffix), x if x is not None and np.isfinite(x) else None)


def compared(label: list[str], ours: list[Cell], theirs: list[Cell]) -> list[list[str]]:
    """Rows `ours` and `paper` under `label`, and `Δ` (ours - paper) where a column has both."""
    deltas = [None if o.value is None or t.value is None else o.value - t.value
              for o, t in zip(ours, theirs)]
    rows = [label + ["ours"] + [c.text for c in ours], label + ["paper"] + [c.text for c in theirs]]
    if any(d is not None for d in deltas):
        rows.append(label + ["Δ"] + [NA if d is None else f"{d:+.1f}" for d in deltas])
    return rows


class Index:
    """Runs of one setting, found by (method, level, variant); remembers which runs it handed
    out since the last `take_used`, so each table can name its runs."""

    def __init__(self, runs: list[Run]):
        self.groups: dict[tuple, list[Run]] = defaultdict(list)
        self.repeats: list[str] = []  # run ids left out: an older run of the same cell and seed
        self.used: set[str] = set()
        newest: dict[tuple, Run] = {}
        for r in sorted(runs, key=lambda r: r.made):
            key = (r.method, r.level, r.variant, r.seed)
            if key in newest:
                self.repeats.append(newest[key].run_id)
            newest[key] = r
        for r in newest.values():
            self.groups[(r.method, r.level, r.variant)].append(r)
        for group in self.groups.values():
            group.sort(key=lambda r: seed_order(r.seed))

    @property
    def methods(self) -> list[str]:
        """The paper's methods and this project's, then those of the claims grid that ran."""
        extra = [m for m in CLAIMS_METHODS if m not in ALL_METHODS
                 and any(key[0] == m for key in self.groups)]
        return list(ALL_METHODS) + extra

    @property
    def levels(self) -> list[str]:
        """The paper's levels, then blackout where it ran."""
        ran = {key[1] for key in self.groups}
        return list(PAPER_LEVELS) + [lv for lv in ("blackout",) if lv in ran]

    def get(self, method: str, level: str, variant: tuple = (),
            seeds: tuple[int, ...] | None = None) -> list[Run]:
        """The runs of one cell, of `seeds` only where given."""
        runs = [r for r in self.groups.get((method, level, tuple(variant)), [])
                if seeds is None or r.seed in seeds]
        self.used.update(r.run_id for r in runs)
        return runs

    def variants(self, method: str, level: str) -> list[tuple]:
        """The variants with runs of `method` at `level`, the preset's (()) first."""
        return sorted((v for m, lv, v in self.groups if (m, lv) == (method, level)),
                      key=lambda v: (v != (), repr(v)))

    def take_used(self) -> list[str]:
        used, self.used = sorted(self.used), set()
        return used


def seed_order(seed: int) -> tuple[int, int]:
    return (PAPER_SEEDS.index(seed) if seed in PAPER_SEEDS else len(PAPER_SEEDS), seed)


def seed_stats(runs: list[Run]) -> tuple[float | None, float | None]:
    scores = [r.score for r in runs if r.score is not None]
    if not scores:
        return None, None
    return float(np.mean(scores)), float(np.std(scores))


def seeds_text(n: int) -> str:
    return f"{n} seed{'s' if n > 1 else ''}"


def score_cell(runs: list[Run]) -> Cell:
    """`mean ± std (n seeds)`: cross-seed std where there are seeds, else within-run std."""
    if not runs:
        return NA_CELL
    mean, std = seed_stats(runs)
    if len(runs) == 1:
        std = runs[0].within_std
    n_evals = min(len(r.evals) for r in runs)
    evals = "" if n_evals >= LAST_N else f", last {n_evals} evals"
    return Cell(f"{fmt(mean)} ± {fmt(std)} ({seeds_text(len(runs))}{evals})", mean)


def paper_score(score: paper.Score | None) -> Cell:
    if score is None:
        return NA_CELL
    return Cell(f"{score.mean:.1f} ± {score.std:.1f} ({seeds_text(score.seeds)})", score.mean)


def mean_last(runs: list[Run], key: str) -> float | None:
    values = [np.mean(r.last(key)) for r in runs if r.last(key)]
    return float(np.mean(values)) if values else None


def percent(x: float | None) -> float | None:
    return None if x is None else 100 * x


def main_table(ix: Index, methods, levels) -> Table:
    rows = [row for m in methods for row in compared(
        [m], [score_cell(ix.get(m, lv)) for lv in levels],
        [paper_score(paper.MAIN.get((m, lv))) for lv in levels])]
    return Table("Main results (last-5 eval average ± std)", ["method", "source", *levels], rows,
                 "± is the cross-seed std with several seeds, the std over the last 5 evaluations "
                 "with one (the paper's mild/moderate sac, gsac and bagsac are seed 42 only). "
                 "Paper: Table tab:main_results; Δ compares the means.")


def stats_table(title: str, label: str, groups: dict[str, list[Run]], by_mean: bool = True) -> Table:
    """Each group's per-seed scores: the paper's mean, CV and worst seed, with a 95% bootstrap
    interval of the mean and the IQM (experiments.stats); overlapping intervals are not ranked.
    Rows run from the highest mean down (`by_mean`) or in the groups' order."""
    cells = {name: c for name, runs in groups.items()
             if (c := cell_stats([r.score for r in runs])) is not None}
    order = sorted(cells.items(), key=lambda kv: -kv[1].mean) if by_mean else cells.items()
    rows = [[name, str(c.n), fmt(c.mean), fmt(percent(c.cv), 1, "%"), fmt(c.worst),
             NA if c.low is None else f"[{c.low:.1f}, {c.high:.1f}]", fmt(c.iqm)]
            for name, c in order]
    return Table(title, [label, "seeds", "mean", "CV", "worst seed", "95% CI of the mean", "IQM"],
                 rows, "CI: percentile bootstrap over seeds (10,000 resamples); IQM: the mean of "
                 "the middle half of seeds. " + ranking_note(cells))


def intervals_table(ix: Index, methods, level: str) -> Table:
    """Each method's seeds at `level`, with intervals (`stats_table`)."""
    return stats_table(f"Intervals ({level}, last-5 eval average per seed)", "method",
                       {m: ix.get(m, level) for m in methods})


def spells_cell(runs: list[Run], kind: str) -> str:
    """Reward per step and crashes per evaluation inside (`blind`) or outside (`clear`) blind
    spells over the last evaluations, mean over seeds; share of steps in them."""
    rows = [e["spells"] for r in runs for e in r.evals[-LAST_N:] if e.get("spells")]
    if not rows:
        return NA
    steps = sum(s[f"{kind}_steps"] for s in rows)
    total = sum(s["blind_steps"] + s["clear_steps"] for s in rows)
    reward = sum(s[f"{kind}_reward_per_step"] * s[f"{kind}_steps"] for s in rows) / max(steps, 1)
    crashes = float(np.mean([s[f"{kind}_crashes"] for s in rows]))
    return f"{reward:.3f}/step, {crashes:.2f} crashes, {100 * steps / max(total, 1):.0f}% of steps"


def memory_table(ix: Index, levels) -> Table:
    """No teacher, three memories: o_t alone (sac), a window of K = 3 observations (sac, K=3)
    and GRU-SAC's recurrent state; mean and 95% interval over seeds per level."""
    kinds = (("sac, o_t only (K=1)", "sac", ()), ("sac, K=3 window", "sac", (("pomdp.history_length", 3),)),
             ("gru-sac, GRU state", "gru-sac", ()))
    rows = []
    for label, method, variant in kinds:
        cells = []
        for lv in levels:
            c = cell_stats([r.score for r in ix.get(method, lv, variant)])
            cells.append(NA if c is None else f"{c.mean:.1f}" + (
                "" if c.low is None else f" [{c.low:.1f}, {c.high:.1f}]") + f" ({seeds_text(c.n)})")
        rows.append([label] + cells)
    return Table("Memory without a teacher: o_t, a K=3 window, a GRU (last-5 eval average)",
                 ["memory", *levels], rows, "Mean over seeds [95% bootstrap interval]; "
                 "overlapping intervals are not a ranking.")


def spells_table(ix: Index, methods) -> Table:
    rows = [[m, spells_cell(ix.get(m, "blackout"), "blind"), spells_cell(ix.get(m, "blackout"), "clear")]
            for m in methods if ix.get(m, "blackout")]
    return Table("Blind spells (blackout): inside and outside them (last-5 evals)",
                 ["method", "in blind spells", "in clear spells"], rows,
                 "Reward per step pooled over every evaluation step; crashes per evaluation of "
                 "5 episodes. The paper has no such POMDP.")


def post_warmup_u(runs: list[Run]) -> float | None:
    """The median u_t after the warmup, every seed's trace pooled."""
    values = [r.column("u") for r in runs]
    kept = [v[v[:, 0] >= r.cfg.guidance.warmup_steps, 1] for r, v in zip(runs, values) if len(v)]
    kept = np.concatenate(kept) if kept else np.empty(0)
    return float(np.median(kept)) if kept.size else None


def disagreement_table(ix: Index, levels) -> Table:
    """The paper's "lower disagreement than GSAC (~3x gap under severe)": gsac's median u_t
    after the warmup over bagsac's, per level."""
    rows = []
    for lv in levels:
        gsac, bagsac = post_warmup_u(ix.get("gsac", lv)), post_warmup_u(ix.get("bagsac", lv))
        ratio = gsac / bagsac if gsac is not None and bagsac else None
        rows.append([lv, NA if gsac is None else f"{gsac:.3g}", NA if bagsac is None else f"{bagsac:.3g}",
                     fmt(ratio, 2, "x")])
    return Table("Ensemble disagreement after the warmup: gsac against bagsac",
                 ["level", "gsac median u_t", "bagsac median u_t", "gsac / bagsac"], rows,
                 "u_t in observation units², every seed's trace pooled. Paper: Fig. "
                 "fig:uncertainty, bagsac lower across all conditions, a ~3x gap under severe.")


def multiseed_table(ix: Index, methods, level: str) -> Table:
    has_paper = level == paper.MULTISEED_LEVEL
    theirs = {s for row in paper.MULTISEED.values() for s in row.per_seed} if has_paper else set()
    seeds = sorted({r.seed for m in methods for r in ix.get(m, level)} | theirs, key=seed_order)
    rows = []
    for m in methods:
        runs = {r.seed: r for r in ix.get(m, level)}
        mean, std = seed_stats(list(runs.values()))
        scores = [r.score for r in runs.values() if r.score is not None]
        several = len(scores) > 1  # CV and worst seed need two seeds
        ours = [num(runs[s].score) if s in runs else NA_CELL for s in seeds] + [
            num(mean), num(100 * std / mean if several and mean else None),
            num(min(scores) if several else None)]
        if not has_paper:
            rows.append([m, "ours"] + [c.text for c in ours])
            continue
        p = paper.MULTISEED.get(m)
        published = [num(p.per_seed.get(s)) for s in seeds] + [num(p.mean), num(p.cv), num(p.min)] \
            if p else [NA_CELL] * (len(seeds) + 3)
        rows += compared([m], ours, published)
    note = ("Paper: Table tab:multiseed; Δ of CV in percentage points." if has_paper else
            "The paper's per-seed table is severe only (its means at this level are in the main "
            "table).")
    return Table(f"Multi-seed, {level} (last-5 per seed)",
                 ["method", "source", *[f"s{s}" for s in seeds], "mean", "CV %", "min"], rows, note)


def collision_table(ix: Index, methods, levels) -> Table:
    rows = []
    for m in methods:
        ours = [num(percent(mean_last(ix.get(m, lv), "collision_rate")), 1, "%") for lv in levels]
        theirs = [num(percent(paper.COLLISION.get((m, lv))), 1, "%") for lv in levels]
        rows += compared([m], ours, theirs)
    return Table("Collision rate (last-5 evals)", ["method", "source", *levels], rows,
                 "Paper: Sec. 4.2 text, fixed lambda=0.01 only; Δ in percentage points.")


def activity_text(a: LambdaActivity) -> str:
    return f"{'~' if a.scaled else ''}{a.count:.0f} ({100 * a.share:.1f}%)"


def variant_text(variant: tuple) -> str:
    return ", ".join(f"{k.split('.')[-1]}={v}" for k, v in variant) or "preset"


def activity_table(ix: Index, methods, levels) -> Table:
    rows = []
    for m in methods:
        for lv in levels:
            for variant in ix.variants(m, lv):
                for r in ix.get(m, lv, variant):
                    a = r.activity
                    p = None if variant else paper.LAMBDA_ACTIVITY.get((m, lv, r.seed))
                    how = NA if a is None else (f"scaled ({a.active_records} of {a.records} "
                                                f"records)" if a.scaled else "exact")
                    delta = NA if a is None or p is None else f"{100 * (a.share - p.share):+.1f}"
                    rows.append([m, lv, variant_text(variant), f"s{r.seed}",
                                 activity_text(a) if a else NA, how,
                                 f"~{p.count:.0f} ({100 * p.share:.1f}%)" if p else NA, delta])
    return Table("Steps with lambda_t > lambda_min + 0.01 (count, % of the run), per run",
                 ["method", "level", "variant", "seed", "ours", "counted", "paper",
                  "Δ share (pp)"], rows,
                 "Exact: serial run, one step record per env step. Scaled (~): cluster run, one "
                 "record every train.log_every updates, count = share of records x run length. "
                 "Paper: Sec. 4.4 text (severe: seed 42; mild/moderate: seed not named), for "
                 "the preset only.")


def activity_cell(runs: list[Run]) -> str:
    """Mean count and share over the runs' seeds (~ if any is scaled)."""
    acts = [r.activity for r in runs if r.activity is not None]
    if not acts:
        return NA
    mark = "~" if any(a.scaled for a in acts) else ""
    return (f"{mark}{np.mean([a.count for a in acts]):.0f} "
            f"({100 * np.mean([a.share for a in acts]):.1f}%)")


def per_level_table(title: str, ix: Index, methods, levels,
                    cell: Callable[[list[Run]], str], note: str = "") -> Table:
    rows = [[m] + [cell(ix.get(m, lv)) if ix.get(m, lv) else NA for lv in levels] for m in methods]
    return Table(title, ["method", *levels], rows, note)


def driving_cell(runs: list[Run]) -> str:
    return (f"{fmt(mean_last(runs, 'mean_speed'))} m/s, "
            f"{fmt(percent(mean_last(runs, 'collision_rate')))}%, "
            f"{fmt(mean_last(runs, 'mean_abs_jerk'), 2)} m/s³")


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
    groups = {ablation_label(method, dotted, v):
              ix.get(method, level, ablation_variant(method, dotted, v), PAPER_SEEDS)
              for v in values}
    name = title.removeprefix("Ablation: ")
    return stats_table(f"Intervals: {name} ({method}, {level})", dotted, groups, by_mean=False)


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

    def occlusion_intervals():
        return stats_table("Intervals: i.i.d. vs Markov occlusion (severe)", "method (occlusion)",
                           {f"{m} ({name})": ix.get(m, "severe", v, PAPER_SEEDS)
                            for m in occluded for name, v in (("iid", ()), ("markov", markov))},
                           by_mean=False)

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
            lambda a=(title, ix, "bagsac", level, dotted, values): ablation_intervals(*a)]
    return builders + [mode_table, mode_intervals, occlusion_table, occlusion_intervals]


def mean_lambda_after_warmup(runs: list[Run]) -> float | None:
    """lambda_t's mean over each run's trace after its warmup, mean over seeds."""
    means = []
    for r in runs:
        trace = r.column("lambda")
        after = trace[trace[:, 0] > r.cfg.guidance.warmup_steps, 1]
        if after.size:
            means.append(after.mean())
    return float(np.mean(means)) if means else None


def _wall(runs: list[Run]) -> float | None:
    walls = [r.summary.get("train_seconds") for r in runs if r.summary.get("train_seconds")]
    return float(np.mean(walls)) if walls else None


def _ensemble_cpu(runs: list[Run]) -> float | None:
    """The ensemble service's CPU seconds over the run, mean over seeds (cluster runs only)."""
    cpu = [p["ensemble-0"]["cpu_s"] for r in runs
           if "ensemble-0" in (p := r.summary.get("cpu", {}).get("processes", {}))]
    return float(np.mean(cpu)) if cpu else None


def tables_for(ix: Index) -> list[Table]:
    """Every table of one setting, each naming the runs it came from."""
    levels, methods = ix.levels, ix.methods
    builders: list[Callable[[], Table]] = [
        lambda: main_table(ix, methods, levels),
        *[lambda lv=lv: multiseed_table(ix, methods, lv) for lv in levels],
        *[lambda lv=lv: intervals_table(ix, methods, lv) for lv in levels],
        lambda: collision_table(ix, methods, levels),
        lambda: disagreement_table(ix, levels),
        lambda: activity_table(ix, [m for m in methods if m != "sac"], levels),
        lambda: per_level_table("Driving: mean speed, collision rate, mean |jerk| (last-5 evals)",
                                ix, methods, levels, driving_cell,
                                "The paper gives no speed or jerk (its collision rates are "
                                "above)."),
        *ablation_builders(ix),
        *([lambda: spells_table(ix, methods)] if "blackout" in levels else []),
        *([lambda: memory_table(ix, [lv for lv in ("blackout", "severe") if lv in levels])]
          if "gru-sac" in methods else []),
    ]
    tables = []
    ix.take_used()
    for build in builders:
        table = build()
        table.runs = ix.take_used()
        tables.append(table)
    return tables


# ----------------------------------------------------------------------------- plots


Series = list[tuple[str, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]]  # label, x, y, band


def learning_curves(ix: Index, level: str) -> Series:
    series = []
    for m in ix.methods:
        runs = ix.get(m, level)
        if not runs:
            continue
        steps = sorted({e["env_step"] for r in runs for e in r.evals})
        by_step = [{e["env_step"]: e["mean_return"] for e in r.evals} for r in runs]
        table = np.array([[row.get(s, np.nan) for s in steps] for row in by_step], dtype=float)
        mean, std = np.nanmean(table, axis=0), np.nanstd(table, axis=0)
        series.append((f"{m} ({seeds_text(len(runs))})", np.asarray(steps, dtype=float), mean,
                       (mean - std, mean + std)))
    return series


BINS = 100  # a trace plot's points: each the median of its share of the run


def binned(runs: list[Run], column: str, total_steps: int) -> tuple[np.ndarray, ...] | None:
    """A trace column of every seed, pooled in BINS bins of env steps: the bins' centres, and
    the median, P10 and P90 of the values in each (empty bins dropped)."""
    data = [r.column(column) for r in runs]
    data = np.concatenate([d for d in data if len(d)]) if any(len(d) for d in data) else None
    if data is None:
        return None
    edges = np.linspace(0, total_steps, BINS + 1)
    which = np.clip(np.digitize(data[:, 0], edges) - 1, 0, BINS - 1)
    rows = [(edges[b:b + 2].mean(), *np.percentile(data[which == b, 1], (50, 10, 90)))
            for b in range(BINS) if np.any(which == b)]
    return tuple(np.asarray(col) for col in zip(*rows))


def trace_series(ix: Index, level: str, methods, column: str) -> Series:
    """Each method's trace column over training, every seed pooled: the median and the
    P10-P90 band in each of BINS windows of env steps."""
    series = []
    for m in methods:
        runs = ix.get(m, level)
        stats = binned(runs, column, runs[0].cfg.train.total_steps) if runs else None
        if stats is not None:
            x, median, p10, p90 = stats
            series.append((f"{m} ({seeds_text(len(runs))})", x, median, (p10, p90)))
    return series


def collision_bars(ix: Index, levels, title: str, episodes: int):
    """Each method's eval collision rate over its last evaluations, per level: a bar for the
    mean over seeds and a dot per seed (None when no level has runs)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = ix.methods
    per_level = {lv: {m: [100 * float(np.mean(r.last("collision_rate"))) for r in ix.get(m, lv)
                          if r.last("collision_rate")] for m in methods} for lv in levels}
    per_level = {lv: {m: v for m, v in cells.items() if v} for lv, cells in per_level.items()}
    per_level = {lv: cells for lv, cells in per_level.items() if cells}
    if not per_level:
        return None
    fig, ax = plt.subplots(figsize=(9, 4.6), layout="constrained")
    fig.suptitle(title)
    width = 0.8 / len(per_level)
    for k, (lv, cells) in enumerate(per_level.items()):
        xs = [methods.index(m) + (k - (len(per_level) - 1) / 2) * width for m in cells]
        bars = ax.bar(xs, [np.mean(v) for v in cells.values()], width, label=lv, alpha=0.7)
        for x, v in zip(xs, cells.values()):
            ax.plot([x] * len(v), v, "o", ms=3, color=bars.patches[0].get_facecolor(), mec="black", mew=0.4)
    ax.set_xticks(range(len(methods)), methods, rotation=20)
    ax.set_xlabel("method")
    ax.set_ylabel(f"collision rate (% of {episodes} episodes, last {LAST_N} evals)")
    ax.legend(title="POMDP level", fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.15),
              ncol=len(per_level), frameon=False)
    return fig


def onset_figure(ix: Index, title: str):
    """lambda_t and log10 u_t at each offset from a blind spell's onset (blackout runs with an
    ensemble): per method the mean over seeds of each run's mean over its onsets, the band its
    seeds' range; None without such runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    per_method = {m: [r for r in ix.get(m, "blackout") if r.onsets.get("onsets")] for m in ix.methods}
    per_method = {m: runs for m, runs in per_method.items() if runs}
    if not per_method:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), squeeze=False, layout="constrained")
    fig.suptitle(title)
    for ax, (series, ylabel) in zip(axes[0], (("lambda", "lambda_t (weight, unitless)"),
                                               ("log10_u", "log10 u_t (u in obs units²)"))):
        for m, runs in per_method.items():
            x = np.asarray(runs[0].onsets["offsets"], dtype=float)
            values = np.array([r.onsets[series] for r in runs], dtype=float)
            line, = ax.plot(x, values.mean(axis=0), label=f"{m} ({seeds_text(len(runs))}, "
                            f"{sum(r.onsets['onsets'] for r in runs)} onsets)")
            if len(runs) > 1:
                ax.fill_between(x, values.min(axis=0), values.max(axis=0), alpha=0.15,
                                color=line.get_color())
        ax.axvline(0.0, color="grey", lw=0.8, ls="--")
        ax.set_xlabel("env steps from the onset of a blind spell (steps)")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=2,
                  frameon=False)
    return fig


def figure(title: str, panels: dict[str, Series], ylabel: str, log: bool = False):
    """One panel per level that has data (None when none has): each with a title, axis labels
    with units and a legend below the axes, where it covers no data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = {level: s for level, s in panels.items() if s}
    if not panels:
        return None
    fig, axes = plt.subplots(1, len(panels), figsize=(max(5 * len(panels), 7), 4.6), squeeze=False,
                             layout="constrained")
    fig.suptitle(title)
    for ax, (level, series) in zip(axes[0], panels.items()):
        for label, x, y, band in series:
            line, = ax.plot(x, y, label=label)
            if band is not None:
                ax.fill_between(x, band[0], band[1], alpha=0.15, color=line.get_color())
        ax.set_title(f"POMDP level: {level}")
        ax.set_xlabel("env step (steps)")
        ax.set_ylabel(ylabel)
        if log:
            ax.set_yscale("log")
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=2,
                  frameon=False)
    return fig


def plot_all(ix: Index, levels, setting_name: str, episodes: int, out: Path
             ) -> list[tuple[Path, list[str]]]:
    """The plots that have data, each with the ids of the runs drawn in it."""
    import matplotlib.pyplot as plt

    def per_level(make: Callable[[str], Series]) -> dict[str, Series]:
        return {lv: make(lv) for lv in levels}

    plots = [
        (f"Learning curves, mean ± std over seeds\n{setting_name}",
         lambda: per_level(lambda lv: learning_curves(ix, lv)),
         f"eval return (reward, mean of {episodes} episodes)", "learning_curves", False),
        (f"lambda_t over training, median and P10-P90 of every seed\n{setting_name}",
         lambda: per_level(lambda lv: trace_series(ix, lv, ("bagsac", "threshold", "linear",
                                                             "bagsac-state"), "lambda")),
         "lambda_t (weight, unitless)", "lambda", False),
        (f"Ensemble disagreement u_t (log scale), median and P10-P90 of every seed\n{setting_name}",
         lambda: per_level(lambda lv: trace_series(ix, lv, ("gsac", "bagsac", "threshold",
                                                             "bagsac-state"), "u")),
         "u_t (obs units²)", "disagreement", True),
        (f"lambda_t, ensemble target obs vs state, median and P10-P90\n{setting_name}",
         lambda: per_level(lambda lv: trace_series(ix, lv, ("bagsac", "bagsac-state"), "lambda")),
         "lambda_t (weight, unitless)", "target_lambda", False),
    ]
    done = []
    for title, panels, ylabel, name, log in plots:
        ix.take_used()
        fig = figure(title, panels(), ylabel, log)
        drawn = ix.take_used()
        if fig is not None:
            fig.savefig(out / f"{name}.png", dpi=110)
            plt.close(fig)
            done.append((out / f"{name}.png", drawn))
    ix.take_used()
    fig = onset_figure(ix, f"Around the onset of a blind spell, after the warmup: mean over onsets, "
                           f"then over seeds\n{setting_name}")
    drawn = ix.take_used()
    if fig is not None:
        fig.savefig(out / "onsets.png", dpi=110)
        plt.close(fig)
        done.append((out / "onsets.png", drawn))
    fig = collision_bars(ix, levels, f"Eval collision rate, mean over seeds and each seed\n"
                                     f"{setting_name}", episodes)
    drawn = ix.take_used()
    if fig is not None:
        fig.savefig(out / "collision_rate.png", dpi=110)
        plt.close(fig)
        done.append((out / "collision_rate.png", drawn))
    return done


# ----------------------------------------------------------------------------- main


def report(runs_dir: Path, out: Path, plots: bool = True, partial: bool = False,
           found: list[Run] | None = None) -> str:
    """The report of the runs under `runs_dir` (or of `found`, already scanned), written to `out`."""
    found = scan(runs_dir) if found is None else found
    runs = [r for r in found if r.usable(partial)]
    failed = sorted(r.run_id for r in found if r.failed)
    unfinished = sorted(r.run_id for r in found if not r.finished and not partial)
    out.mkdir(parents=True, exist_ok=True)
    parts = [f"# Report: {len(runs)} runs under {runs_dir}\n"]
    if failed:
        parts.append(f"Failed runs left out: {', '.join(failed)}\n")
    if unfinished:
        parts.append(f"Unfinished runs left out (--partial keeps them): {', '.join(unfinished)}\n")
    if not runs:
        parts.append(f"No runs with evaluations under {runs_dir}.\n")
    by_setting: dict[tuple[str, int, int, int], list[Run]] = defaultdict(list)
    for r in runs:
        by_setting[r.setting].append(r)
    for (env_id, steps, every, episodes), setting_runs in sorted(by_setting.items()):
        name = f"{env_id}, {steps} steps, eval every {every} steps on {episodes} episodes"
        ix = Index(setting_runs)
        parts.append(f"## {name}\n")
        if ix.repeats:
            parts.append(f"Older repeats of a cell and seed left out: "
                         f"{', '.join(sorted(ix.repeats))}\n")
        setting_dir = out / f"{env_id}-{steps}-ev{every}x{episodes}"
        setting_dir.mkdir(parents=True, exist_ok=True)
        for stale in setting_dir.glob("*.csv"):  # tables are numbered: none may outlive a renumbering
            stale.unlink()
        for i, table in enumerate(tables_for(ix)):
            parts.append(table.markdown())
            slug = "".join(c if c.isalnum() else "_" for c in table.title.lower()).strip("_")[:60]
            table.write_csv(setting_dir / f"{i:02d}_{slug}.csv")
        if plots:
            for path, drawn in plot_all(ix, ix.levels, name, episodes, setting_dir):
                parts.append(f"![{path.stem}]({path.relative_to(out)})\n\n"
                             f"Runs ({len(drawn)}): {', '.join(drawn)}\n")
    text = "\n".join(parts)
    (out / "report.md").write_text(text)
    return text


def runs_in_report(path: Path) -> int | None:
    """How many runs an existing report.md was made from (None: no report there)."""
    try:
        first = path.read_text().splitlines()[0]
    except (OSError, IndexError):
        return None
    words = first.removeprefix("# Report: ").split()
    return int(words[0]) if words and words[0].isdigit() else None


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m experiments.report", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--runs-dir", type=Path, default=Path("runs"), help="full run directories")
    source.add_argument("--results", type=Path, dest="runs_dir",
                        help="compact results (experiments.export) instead of runs/")
    parser.add_argument("--out", type=Path, default=None, help="default: <runs-dir>/report")
    parser.add_argument("--no-plots", action="store_true")
    parser.add_argument("--partial", action="store_true", help="include unfinished runs")
    parser.add_argument("--force", action="store_true",
                        help="write over a report made from more runs than this one")
    args = parser.parse_args(argv)
    out = args.out or args.runs_dir / "report"
    found = scan(args.runs_dir)
    had, usable = runs_in_report(out / "report.md"), sum(r.usable(args.partial) for r in found)
    if had is not None and usable < had and not args.force:
        print(f"report: {out / 'report.md'} was made from {had} runs and {args.runs_dir} has "
              f"{usable} to report; not written over (--force writes it)", file=sys.stderr)
        raise SystemExit(1)
    print(report(args.runs_dir, out, plots=not args.no_plots, partial=args.partial, found=found))
    print(f"(written to {out}/report.md, CSVs and PNGs beside it)")


if __name__ == "__main__":
    main()
