"""The report's tables (experiments.report): cells and their Markdown and CSV, the index of
runs by cell, and the main, multi-seed, interval, collision, disagreement, λ_t-activity,
driving, blind-spell, onset and memory tables."""

from __future__ import annotations

import csv
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from common.config import POMDP_LEVELS
from experiments import paper
from experiments.collapse import SETTLED_SHARE, WINDOW
from experiments.grids import ALL_METHODS, CLAIMS_METHODS, PAPER_LEVELS, PAPER_SEEDS
from experiments.runs import ACTIVE_MARGIN, LAST_N, LambdaActivity, Run
from experiments.stats import (
    BOOTSTRAP_FROM,
    FAMILY_ALPHA,
    cell_stats,
    interval_text,
    pairwise,
    ranking_note,
    seeds_for_gap,
)

NA = "n/a"
INTERVAL_NOTE = (f"Interval: the seeds' range below {BOOTSTRAP_FROM} seeds, the 95% percentile "
                 f"bootstrap of the mean over seeds (10,000 resamples) from {BOOTSTRAP_FROM} on; "
                 "n is the seeds.")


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
    codes: dict[str, int] = field(default_factory=dict)  # code label -> runs it made

    def markdown(self) -> str:
        lines = [f"### {self.title}", ""]
        if len(self.codes) > 1:
            lines += [f"**Mixes {len(self.codes)} code versions** (below): compare its rows "
                      "with care.", ""]
        if self.note:
            lines += [self.note, ""]
        lines.append("| " + " | ".join(self.header) + " |")
        lines.append("|" + "---|" * len(self.header))
        lines += ["| " + " | ".join(row) + " |" for row in self.rows]
        lines += ["", f"Runs ({len(self.runs)}): {', '.join(self.runs) if self.runs else 'none'}"]
        if self.codes:
            lines.append("Code: " + ", ".join(f"{code} ({n} run{'s' if n > 1 else ''})"
                                              for code, n in sorted(self.codes.items())))
        return "\n".join(lines) + "\n"

    def write_csv(self, path: Path) -> None:
        with path.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(self.header)
            writer.writerows(self.rows)


def fmt(x: float | None, digits: int = 1, suffix: str = "") -> str:
    return NA if x is None or not np.isfinite(x) else f"{x:.{digits}f}{suffix}"


def significant(x: float | None) -> str:
    """3 significant digits: u_t's scale differs by target and level, and the compact trace
    keeps 4, so a report from compact results reads the same as one from the full runs."""
    return NA if x is None else f"{x:.3g}"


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
        self.code = {r.run_id: r.code for r in runs}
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

    def cells(self, methods, levels):
        """(method, level, variant, runs) of every cell with runs, in the given orders."""
        for m in methods:
            for lv in levels:
                for variant in self.variants(m, lv):
                    yield m, lv, variant, self.get(m, lv, variant)

    def take_used(self) -> list[str]:
        used, self.used = sorted(self.used), set()
        return used

    def codes(self, run_ids: list[str]) -> dict[str, int]:
        """How many of the runs each code version made."""
        return dict(Counter(self.code[r] for r in run_ids))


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
    """Each group's per-seed scores: the paper's mean, CV and worst seed, with an interval of
    the mean labelled by its kind and n, and the IQM (experiments.stats); overlapping intervals
    are not ranked.
    Rows run from the highest mean down (`by_mean`) or in the groups' order."""
    cells = {name: c for name, runs in groups.items()
             if (c := cell_stats([r.score for r in runs])) is not None}
    order = sorted(cells.items(), key=lambda kv: -kv[1].mean) if by_mean else cells.items()
    rows = [[name, str(c.n), fmt(c.mean), fmt(percent(c.cv), 1, "%"), fmt(c.worst),
             interval_text(c), fmt(c.iqm)]
            for name, c in order]
    return Table(title, [label, "seeds", "mean", "CV", "worst seed", "interval of the mean", "IQM"],
                 rows, INTERVAL_NOTE + " IQM: the mean of the middle half of seeds. "
                 + ranking_note(cells))


def intervals_table(ix: Index, methods, level: str) -> Table:
    """Each method's seeds at `level`, with intervals (`stats_table`)."""
    return stats_table(f"Intervals ({level}, last-5 eval average per seed)", "method",
                       {m: ix.get(m, level) for m in methods})


class SpellStats(NamedTuple):
    reward_per_step: float
    speed: float  # m/s
    crashes_per_1k: float  # crashes per 1,000 steps
    share: float  # of all evaluation steps
    crashes: int


def spells_stats(runs: list[Run], kind: str) -> SpellStats | None:
    """Inside (`blind`) or outside (`clear`) blind spells, pooled over the steps of every
    seed's last evaluations; None without spell records."""
    rows = [e["spells"] for r in runs for e in r.evals[-LAST_N:] if e.get("spells")]
    steps = sum(s[f"{kind}_steps"] for s in rows)
    if not steps:
        return None
    total = sum(s["blind_steps"] + s["clear_steps"] for s in rows)

    def pooled(field: str) -> float:
        return sum(s[f"{kind}_{field}"] * s[f"{kind}_steps"] for s in rows) / steps

    crashes = sum(s[f"{kind}_crashes"] for s in rows)
    return SpellStats(pooled("reward_per_step"), pooled("mean_speed"), 1000 * crashes / steps,
                      steps / total, crashes)


ONSET_FIRST = 5  # the first steps of a blind spell: offsets 0..4 from its onset


def onset_profile(run: Run) -> dict[str, float]:
    """One run's onsets.json in numbers: lambda_t's mean over the 10 steps before an onset and
    over its first ONSET_FIRST steps, and u_t's ratio between the two (geometric means)."""
    o = run.onsets
    x = np.asarray(o["offsets"])
    lam, log_u = np.asarray(o["lambda"], dtype=float), np.asarray(o["log10_u"], dtype=float)
    before, first = x < 0, (x >= 0) & (x < ONSET_FIRST)
    return {"onsets": o["onsets"], "lambda_before": float(lam[before].mean()),
            "lambda_first": float(lam[first].mean()),
            "u_ratio": float(10 ** (np.nanmean(log_u[first]) - np.nanmean(log_u[before])))}


def onsets_table(ix: Index, methods) -> Table:
    """lambda_t and u_t just before and at the onset of a blind spell, and their peaks after
    it: each run's mean over its onsets, then the mean over seeds (and the seeds' range)."""
    rows = []
    for m in methods:
        runs = [r for r in ix.get(m, "blackout") if r.onsets.get("onsets")]
        if not runs:
            continue
        profiles = [onset_profile(r) for r in runs]
        x = np.asarray(runs[0].onsets["offsets"])
        lam = np.mean([r.onsets["lambda"] for r in runs], axis=0)
        log_u = np.nanmean([r.onsets["log10_u"] for r in runs], axis=0)
        after = x >= 0
        peak_lam = np.argmax(np.where(after, lam, -np.inf))
        peak_u = np.nanargmax(np.where(after, log_u, -np.inf))
        u_before = np.nanmean(log_u[x < 0])
        ratios = [p["u_ratio"] for p in profiles]
        rows.append([m, str(len(runs)), str(sum(p["onsets"] for p in profiles)),
                     significant(np.mean([p["lambda_before"] for p in profiles])),
                     significant(np.mean([p["lambda_first"] for p in profiles])),
                     f"{significant(lam[peak_lam])} at +{x[peak_lam]}",
                     f"{np.mean(ratios):.2f}x ({min(ratios):.2f}-{max(ratios):.2f})",
                     f"{10 ** (log_u[peak_u] - u_before):.2f}x at +{x[peak_u]}"])
    return Table("Blind-spell onsets (blackout): lambda_t and u_t around them, after the warmup",
                 ["method", "seeds", "onsets", "lambda_t, 10 steps before",
                  f"lambda_t, first {ONSET_FIRST} steps", "lambda_t peak after (offset)",
                  f"u_t first {ONSET_FIRST} / before (seeds' range)", "u_t peak / before (offset)"],
                 rows, "Each run's mean over its onsets (onsets.json), then the mean over seeds; "
                 "u_t as geometric means. Offset 0 is the first blind o_t.")


def memory_table(ix: Index, levels) -> Table:
    """No teacher, three memories: o_t alone (sac), a window of K = 3 observations (sac, K=3)
    and GRU-SAC's recurrent state; per level, each of the claims grid's seeds (the paper's
    three, for every row alike), their mean and 95% interval, and the collision rate and mean
    speed of their last evaluations."""
    kinds = (("sac, o_t only (K=1)", "sac", ()), ("sac, K=3 window", "sac", (("pomdp.history_length", 3),)),
             ("gru-sac, GRU state", "gru-sac", ()))
    rows = []
    for lv in levels:
        for label, method, variant in kinds:
            runs = {r.seed: r for r in ix.get(method, lv, variant, PAPER_SEEDS)}
            c = cell_stats([r.score for r in runs.values()])
            if c is None:
                continue
            rows.append([label, lv, *[fmt(runs[s].score) if s in runs else NA for s in PAPER_SEEDS],
                         fmt(c.mean), interval_text(c),
                         fmt(percent(mean_last(list(runs.values()), "collision_rate")), 1, "%"),
                         fmt(mean_last(list(runs.values()), "mean_speed"), 1)])
    return Table("Memory without a teacher: o_t, a K=3 window, a GRU (last-5 eval average)",
                 ["memory", "level", *[f"s{s}" for s in PAPER_SEEDS], "mean", "interval",
                  "collisions", "speed (m/s)"], rows,
                 INTERVAL_NOTE + " Overlapping intervals are not a ranking. Collisions and "
                 "speed: over the last-5 evaluations, mean over seeds.")


def spells_table(ix: Index, methods) -> Table:
    rows = []
    for m in methods:
        blind, clear = (spells_stats(ix.get(m, "blackout"), kind) for kind in ("blind", "clear"))
        if blind and clear:
            rows.append([m, f"{blind.reward_per_step:.3f}", f"{clear.reward_per_step:.3f}",
                         f"{blind.speed:.1f}", f"{clear.speed:.1f}",
                         f"{blind.crashes_per_1k:.1f} ({blind.crashes})",
                         f"{clear.crashes_per_1k:.1f} ({clear.crashes})",
                         f"{100 * blind.share:.0f}%"])
    return Table("Blind spells (blackout): inside and outside them (last-5 evals)",
                 ["method", "reward/step, blind", "reward/step, clear", "speed, blind (m/s)",
                  "speed, clear (m/s)", "crashes per 1k steps, blind",
                  "crashes per 1k steps, clear", "steps in blind spells"], rows,
                 "Every seed's last-5 evaluations pooled, step by step; a crash counts in the "
                 "spell it happens in (in brackets: the crashes counted). The paper has no such "
                 "POMDP.")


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
        if not has_paper:  # nothing to compare with, so a method without runs has no row
            if runs:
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
    for m, lv, variant, runs in ix.cells(methods, levels):
        for r in runs:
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


def protocol_text(cohort: tuple[str, str]) -> str:
    mode, repeat = cohort
    return mode + (f", repeat {repeat}" if repeat else "")


def cohorts_table(runs: list[Run]) -> Table:
    """Every cell (method, level, variant) with runs under more than one protocol (serial or
    cluster, a repeat tag), one row per protocol: its seeds, their mean and interval, the mean
    policy lag (0 serial) and the code versions."""
    cells: dict[tuple, dict[tuple, dict[int, Run]]] = defaultdict(lambda: defaultdict(dict))
    for r in sorted(runs, key=lambda r: r.made):  # the newest of a seed within a protocol
        cells[(r.method, r.level, r.variant)][r.cohort][r.seed] = r
    rows, used = [], []
    for (method, level, variant), by_cohort in sorted(cells.items(), key=lambda kv: (
            kv[0][1], kv[0][0], repr(kv[0][2]))):
        if len(by_cohort) < 2:
            continue
        for cohort in sorted(by_cohort, key=lambda c: (bool(c[1]), c[0] != "cluster", c[1])):
            seeded = sorted(by_cohort[cohort].values(), key=lambda r: seed_order(r.seed))
            c = cell_stats([r.score for r in seeded])
            if c is None:
                continue
            used += [r.run_id for r in seeded]
            rows.append([method, level, variant_text(variant), protocol_text(cohort),
                         " ".join(f"s{r.seed}" for r in seeded), fmt(c.mean), interval_text(c),
                         fmt(float(np.mean([r.policy_lag for r in seeded]))),
                         ", ".join(sorted({r.code for r in seeded}))])
    table = Table("Each cell under each protocol (last-5 eval average over seeds)",
                  ["method", "level", "variant", "protocol", "seeds", "mean", "interval",
                   "policy lag (updates)", "code"], rows,
                  "A cell with runs of more than one protocol: serial (Algorithm 1, lag 0) or "
                  "the cluster, and repeats under a tag. Policy lag: the summaries' mean updates "
                  "between the acting policy and the learner's, averaged over seeds.")
    table.runs = sorted(used)
    return table


def pairwise_table(ix: Index, methods, level: str) -> Table:
    """Every pair of guided methods at `level` with two seeds or more each: the probability of
    improvement P(a > b) with its interval, and the Mann-Whitney test, Holm-corrected over the
    level's pairs (experiments.stats.pairwise)."""
    scores = {m: [r.score for r in ix.get(m, level) if r.score is not None] for m in methods}
    pairs = pairwise(scores)
    rows = [[p.a, p.b, f"{p.n_a}, {p.n_b}", f"{p.p_improve:.2f}", f"[{p.low:.2f}, {p.high:.2f}]",
             f"{p.p_value:.3g}", f"{p.p_holm:.3g}", "yes" if p.different else "no"] for p in pairs]
    return Table(f"Probability of improvement, guided pairs ({level})",
                 ["a", "b", "seeds (a, b)", "P(a > b)", "95% bootstrap interval", "p", "p (Holm)",
                  f"different at FWER {FAMILY_ALPHA}"], rows,
                 f"P(a > b): the share of seed pairs where a scores above b (Agarwal et al. 2021), "
                 f"its interval a stratified bootstrap over each method's seeds; p: two-sided exact "
                 f"Mann-Whitney U test; Holm's correction over the {len(pairs)} pairs compared at "
                 f"this level holds the family-wise error rate at {FAMILY_ALPHA}."
                 + (" With 3 seeds each no p falls below 0.1, so no pair can be called different."
                    if pairs and max(max(p.n_a, p.n_b) for p in pairs) <= 3 else ""))


def seeds_needed_table(ix: Index, methods, level: str, gap: float = 10.0) -> Table:
    """How many seeds a method needs for a `gap`-point difference to be found (80% power, a
    two-sided test at FAMILY_ALPHA), from each method's own seed spread and from the pooled one."""
    spreads = {m: np.std([r.score for r in runs], ddof=1) for m in methods
               if len(runs := [r for r in ix.get(m, level) if r.score is not None]) >= 3}
    rows = [[m, f"{sd:.1f}", str(seeds_for_gap(sd, gap))] for m, sd in spreads.items()]
    if spreads:
        pooled = float(np.sqrt(np.mean([sd ** 2 for sd in spreads.values()])))
        rows.append(["pooled", f"{pooled:.1f}", str(seeds_for_gap(pooled, gap))])
    return Table(f"Seeds per method to separate a {gap:g}-point gap ({level})",
                 ["method", "seed std (sample)", "seeds per method"], rows,
                 f"n = 2 (z_0.975 + z_0.8)^2 std^2 / {gap:g}^2: a two-sided two-sample test at "
                 f"{FAMILY_ALPHA} finds a true {gap:g}-point difference with probability 0.8 "
                 "(normal approximation; Holm's correction over many pairs asks for more). "
                 "Pooled: the root mean of the methods' variances.")


def collapse_table(ix: Index, methods, levels) -> Table:
    """Per run of a calibrated schedule: lambda_t's activity and how soon after the warmup it
    falls to lambda_min (experiments.collapse), beside the paper's ~3K steps."""
    rows = []
    for m, lv, variant, runs in ix.cells(methods, levels):
        for r in runs:
            c = r.collapse
            if c is not None:
                rows.append([m, lv, variant_text(variant), f"s{r.seed}",
                             f"{100 * c.active_share:.1f}%", f"{100 * c.active_after:.1f}%",
                             NA if c.first_at_min is None else str(c.first_at_min),
                             NA if c.settled is None else str(c.settled)])
    return Table("lambda_t after the warmup: activity and collapse, per run",
                 ["method", "level", "variant", "seed", "active, whole run", "active after W",
                  "steps to lambda_min", "steps to settled"], rows,
                 f"Active: lambda_t > lambda_min + {ACTIVE_MARGIN}. Steps counted from the "
                 f"warmup's end: to the first lambda_t at lambda_min, and to the first "
                 f"{WINDOW:,}-step window active under {100 * SETTLED_SHARE:.0f}% (it stays down). "
                 "Paper (Sec. 4.4): active on ~3% of steps at mild and moderate, 5.6% at severe "
                 "(seed 42), lambda_min within ~3K steps at every level.")


def transfer_table(ix: Index, methods, levels) -> Table:
    """Each method and training level with scored policies (experiments.transfer): the mean
    return over seeds at each POMDP level it was scored at, on the same scenarios for all."""
    rows, scored_at, episodes = [], list(POMDP_LEVELS), set()
    for m, trained, variant, cell_runs in ix.cells(methods, levels):
        runs = [r for r in cell_runs if r.transfer]
        if not runs:
            continue
        episodes.update(r.transfer["episodes"] for r in runs)
        cells = []
        for lv in scored_at:
            values = [r.transfer["scores"][lv]["mean_return"] for r in runs
                      if lv in r.transfer["scores"]]
            cells.append(fmt(float(np.mean(values))) if values else NA)
        rows.append([m, variant_text(variant), trained, str(len(runs)), *cells])
    return Table("Transfer: trained at one level, scored at each (mean return, mean over seeds)",
                 ["method", "variant", "trained at", "seeds", *scored_at], rows,
                 f"Each run's policy.pt, its deterministic control actor on o_t, over "
                 f"{', '.join(str(e) for e in sorted(episodes)) or 'n/a'} episodes seeded "
                 "10,000 + i at every level (`python -m experiments.transfer`).")
