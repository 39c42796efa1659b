"""`python -m experiments.report [--runs-dir runs] [--out runs/report]`: the paper's tables and
plots from the run files (serial or cluster runs; both write the same metrics.jsonl).

Runs are grouped by setting (env, total steps) and, within it, by method, level and variant
(the config fields that differ from the method's preset). Tables are printed as Markdown,
written to report.md and one CSV each; plots are PNGs. A cell with no run says `n/a`.

Definitions: a run's score is the mean of its last 5 evaluations' mean returns ("last-5");
its within-run std is the std of those 5 values; across seeds, mean and (population) std of
the per-seed scores, CV = std / mean. Collision rate, speed and jerk are means over the same
last 5 evaluations. "Steps with lambda > lambda_min + 0.01" counts env steps of the step records
(every step in serial runs; cluster runs log every `train.log_every` updates, so their count is
scaled to the run's length and marked ~).
"""

from __future__ import annotations

import argparse
import csv
import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from common.config import RunConfig, config_differences, from_dict, lookup, preset
from common.metrics import read_metrics
from experiments.grids import ALL_METHODS, PAPER_LEVELS, PAPER_SEEDS

LAST_N = 5
NA = "n/a"
# fields that never make a run a variant of its method
NOT_A_VARIANT = {"run_id", "method", "runs_dir", "pomdp.level", "env.env_id", "train.seed",
                 "train.total_steps", "train.progress_every", "train.torch_threads",
                 "train.eval_every", "train.eval_episodes", "train.log_every", "env.accelerated"}
CLUSTER_FIELDS_PREFIX = "cluster."


@dataclass
class Run:
    """One finished (or partial) run read back from its directory."""

    run_id: str
    cfg: RunConfig
    variant: tuple[tuple[str, Any], ...]
    evals: list[dict[str, Any]]
    lam: np.ndarray  # (n, 2): env_step, lambda
    u: np.ndarray  # (n, 2): env_step, u
    serial: bool
    made: float  # when the run started (its config file's mtime)
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def method(self) -> str:
        return self.cfg.method

    @property
    def level(self) -> str:
        return self.cfg.pomdp.level

    @property
    def seed(self) -> int:
        return self.cfg.train.seed

    @property
    def setting(self) -> tuple[str, int, int, int]:
        """What runs must share to be compared: env, length and evaluation protocol."""
        tr = self.cfg.train
        return self.cfg.env.env_id, tr.total_steps, tr.eval_every, tr.eval_episodes

    def last(self, key: str) -> list[float]:
        return [float(e[key]) for e in self.evals[-LAST_N:] if e.get(key) is not None]

    @property
    def score(self) -> float | None:
        values = self.last("mean_return")
        return float(np.mean(values)) if values else None

    @property
    def within_std(self) -> float | None:
        values = self.last("mean_return")
        return float(np.std(values)) if values else None


def variant_of(cfg: RunConfig) -> tuple[tuple[str, Any], ...]:
    base = preset(cfg.method, cfg.pomdp.level, cfg.env.env_id, cfg.train.seed, cfg.train.total_steps)
    mine = cfg.to_dict()
    diffs = [d for d in config_differences(mine, base.to_dict())
             if d not in NOT_A_VARIANT and not d.startswith(CLUSTER_FIELDS_PREFIX)]
    return tuple((d, lookup(mine, d)) for d in diffs)


def load_run(run_dir: Path) -> Run | None:
    try:
        cfg = from_dict(json.loads((run_dir / "config.json").read_text()))
    except (OSError, ValueError):
        return None
    metrics = run_dir / "metrics.jsonl"
    if not metrics.exists():
        return None
    evals, lam, u, summary = [], [], [], {}
    for r in read_metrics(metrics):
        kind = r.get("kind")
        if kind == "eval":
            evals.append(r)
        elif kind == "step":
            lam.append((r["env_step"], r["lambda"]))
            if r.get("u") is not None:
                u.append((r["env_step"], r["u"]))
        elif kind == "summary":
            summary = r
    evals.sort(key=lambda e: e["env_step"])
    return Run(run_dir.name, cfg, variant_of(cfg), evals, np.asarray(lam, dtype=float).reshape(-1, 2),
               np.asarray(u, dtype=float).reshape(-1, 2), (run_dir / "serial.rrd").exists(),
               (run_dir / "config.json").stat().st_mtime, summary)


def load_runs(runs_dir: Path, partial: bool = False) -> list[Run]:
    """Runs with evaluations; unfinished ones (no summary record) only if `partial`."""
    runs = [load_run(d) for d in sorted(runs_dir.iterdir()) if d.is_dir()] if runs_dir.exists() else []
    return [r for r in runs if r is not None and r.evals and (partial or r.summary)]


# ----------------------------------------------------------------------------- tables


@dataclass
class Table:
    title: str
    header: list[str]
    rows: list[list[str]]
    note: str = ""

    def markdown(self) -> str:
        lines = [f"### {self.title}", ""]
        if self.note:
            lines += [self.note, ""]
        lines.append("| " + " | ".join(self.header) + " |")
        lines.append("|" + "---|" * len(self.header))
        lines += ["| " + " | ".join(row) + " |" for row in self.rows]
        return "\n".join(lines) + "\n"

    def write_csv(self, path: Path) -> None:
        with path.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(self.header)
            writer.writerows(self.rows)


def fmt(x: float | None, digits: int = 1, suffix: str = "") -> str:
    return NA if x is None or not np.isfinite(x) else f"{x:.{digits}f}{suffix}"


class Index:
    """Runs of one setting, found by (method, level, variant)."""

    def __init__(self, runs: list[Run]):
        self.groups: dict[tuple, list[Run]] = defaultdict(list)
        self.repeats: list[str] = []  # run ids left out: an older run of the same cell and seed
        newest: dict[tuple, Run] = {}
        for r in sorted(runs, key=lambda r: r.made):
            key = (r.method, r.level, r.variant, r.seed)
            if key in newest:
                self.repeats.append(newest[key].run_id)
            newest[key] = r
        for r in newest.values():
            self.groups[(r.method, r.level, r.variant)].append(r)
        for group in self.groups.values():
            group.sort(key=lambda r: (PAPER_SEEDS.index(r.seed) if r.seed in PAPER_SEEDS else 99, r.seed))

    def get(self, method: str, level: str, variant: tuple = ()) -> list[Run]:
        return self.groups.get((method, level, tuple(variant)), [])


def seed_stats(runs: list[Run]) -> tuple[float | None, float | None]:
    scores = [r.score for r in runs if r.score is not None]
    if not scores:
        return None, None
    return float(np.mean(scores)), float(np.std(scores))


def score_cell(runs: list[Run]) -> str:
    """`mean ± std (n seeds)`: cross-seed std where there are seeds, else within-run std."""
    if not runs:
        return NA
    mean, std = seed_stats(runs)
    if len(runs) == 1:
        std = runs[0].within_std
    n_evals = min(len(r.evals) for r in runs)
    evals = "" if n_evals >= LAST_N else f", last {n_evals} evals"
    return f"{fmt(mean)} ± {fmt(std)} ({len(runs)} seed{'s' if len(runs) > 1 else ''}{evals})"


def mean_last(runs: list[Run], key: str) -> float | None:
    values = [np.mean(r.last(key)) for r in runs if r.last(key)]
    return float(np.mean(values)) if values else None


def main_table(ix: Index, methods, levels) -> Table:
    rows = [[m] + [score_cell(ix.get(m, lv)) for lv in levels] for m in methods]
    return Table("Main results (last-5 eval average ± std)", ["method", *levels], rows,
                 "± is the cross-seed std with several seeds, the std over the last 5 evaluations "
                 "with one.")


def multiseed_table(ix: Index, methods, level: str) -> Table:
    seeds = sorted({r.seed for m in methods for r in ix.get(m, level)},
                   key=lambda s: (PAPER_SEEDS.index(s) if s in PAPER_SEEDS else 99, s))
    rows = []
    for m in methods:
        runs = {r.seed: r for r in ix.get(m, level)}
        mean, std = seed_stats(list(runs.values()))
        scores = [r.score for r in runs.values() if r.score is not None]
        cv = 100 * std / mean if mean and len(scores) > 1 else None  # CV needs two seeds
        rows.append([m] + [fmt(runs[s].score) if s in runs else NA for s in seeds]
                    + [fmt(mean), fmt(cv), fmt(min(scores)) if len(scores) > 1 else NA])
    return Table(f"Multi-seed, {level} (last-5 per seed)", ["method", *[f"s{s}" for s in seeds],
                                                             "mean", "CV %", "min"], rows)


def per_level_table(title: str, ix: Index, methods, levels,
                    cell: Callable[[list[Run]], str], note: str = "") -> Table:
    rows = [[m] + [cell(ix.get(m, lv)) if ix.get(m, lv) else NA for lv in levels] for m in methods]
    return Table(title, ["method", *levels], rows, note)


def lambda_activity(runs: list[Run]) -> str:
    counts, fractions, approx = [], [], False
    for r in runs:
        if len(r.lam) == 0:
            continue
        active = r.lam[:, 1] > r.cfg.guidance.lambda_min + 0.01
        fraction = float(active.mean())
        approx |= not r.serial
        fractions.append(fraction)
        counts.append(fraction * r.cfg.train.total_steps if not r.serial else float(active.sum()))
    if not counts:
        return NA
    mark = "~" if approx else ""
    return f"{mark}{np.mean(counts):.0f} ({100 * np.mean(fractions):.1f}%)"


def driving_cell(runs: list[Run]) -> str:
    return (f"{fmt(mean_last(runs, 'mean_speed'))} m/s, "
            f"{fmt(None if mean_last(runs, 'collision_rate') is None else 100 * mean_last(runs, 'collision_rate'))}%, "
            f"{fmt(mean_last(runs, 'mean_abs_jerk'), 2)} m/s³")


def ensemble_params(cfg: RunConfig) -> int:
    e = cfg.ensemble
    dims = [cfg.history_dim + 2] + [e.hidden_size] * e.num_layers + [cfg.env.state_dim]
    return e.num_members * sum(a * b + b for a, b in zip(dims[:-1], dims[1:]))


def ablation_table(title: str, ix: Index, method: str, level: str, dotted: str, values,
                   extra: dict[str, Callable[[list[Run], Any], str]] | None = None) -> Table:
    base = getattr(getattr(preset(method), dotted.split(".")[0]), dotted.split(".")[1])
    extra = extra or {}
    rows = []
    for v in values:
        runs = ix.get(method, level, () if v == base else ((dotted, v),))
        mean = seed_stats(runs)[0]
        std = runs[0].within_std if len(runs) == 1 else seed_stats(runs)[1]
        rows.append([str(v) + (" (default)" if v == base else ""), fmt(mean), fmt(std),
                     str(len(runs)) if runs else NA] + [f(runs, v) for f in extra.values()])
    return Table(f"{title} ({method}, {level})", [dotted, "last-5 avg", "std", "seeds", *extra], rows)


def ablation_tables(ix: Index) -> list[Table]:
    def params(runs, v):
        return f"+{ensemble_params(runs[0].cfg) / 1000:.0f}K" if runs else NA

    one_member = _wall(ix.get("bagsac", "moderate", (("ensemble.num_members", 1),)))

    def train_time(runs, v):
        wall = _wall(runs)
        if wall is None:
            return NA
        ratio = f" ({wall / one_member:.2f}x N=1)" if one_member else ""
        return f"{wall:.0f} s{ratio}"

    def best(runs, v):
        return fmt(max(e["mean_return"] for r in runs for e in r.evals)) if runs else NA

    def input_dim(runs, v):
        return str(25 * int(v))

    tables = [
        ablation_table("Ablation: ensemble size", ix, "bagsac", "moderate", "ensemble.num_members",
                       (1, 3, 5, 7), {"params": params, "train time": train_time}),
        ablation_table("Ablation: history length", ix, "bagsac", "moderate", "pomdp.history_length",
                       (1, 2, 3, 5), {"input dim": input_dim}),
        ablation_table("Ablation: warmup", ix, "bagsac", "severe", "guidance.warmup_steps",
                       (800, 2000, 3000, 5000), {"best eval": best}),
        ablation_table("Ablation: lambda_max", ix, "bagsac", "moderate", "guidance.lambda_max",
                       (0.1, 0.25, 0.5, 1.0)),
    ]
    mode_rows = []
    for label, m in (("none (vanilla SAC)", "sac"), ("fixed (lambda=0.1)", "gsac"),
                     ("threshold", "threshold"), ("adaptive (bagsac)", "bagsac")):
        runs = ix.get(m, "moderate")
        std = runs[0].within_std if len(runs) == 1 else seed_stats(runs)[1]
        mode_rows.append([label, fmt(seed_stats(runs)[0]), fmt(std), str(len(runs)) if runs else NA])
    tables.append(Table("Ablation: guidance mode (moderate)", ["mode", "last-5 avg", "std", "seeds"],
                        mode_rows))
    markov = (("pomdp.mean_burst_length", 5.0), ("pomdp.occlusion_mode", "markov"))
    occ_rows = []
    for m in ("bagsac", "bagsac-state", "linear"):
        occ_rows.append([m, score_cell(ix.get(m, "severe")), score_cell(ix.get(m, "severe", markov)),
                         lambda_activity(ix.get(m, "severe")), lambda_activity(ix.get(m, "severe", markov))])
    tables.append(Table("Ablation: i.i.d. vs Markov occlusion (severe, mean burst 5 steps)",
                        ["method", "iid last-5", "markov last-5", "iid lambda-active steps",
                         "markov lambda-active steps"], occ_rows))
    return tables


def _wall(runs: list[Run]) -> float | None:
    walls = [r.summary.get("train_seconds") for r in runs if r.summary.get("train_seconds")]
    return float(np.mean(walls)) if walls else None


# ----------------------------------------------------------------------------- plots


def smooth(x: np.ndarray, window: int) -> np.ndarray:
    if len(x) < window or window <= 1:
        return x
    kernel = np.ones(window) / window
    return np.convolve(x, kernel, mode="valid")


def plot_all(ix: Index, levels, setting_name: str, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []

    def figure(title):
        fig, axes = plt.subplots(1, len(levels), figsize=(5 * len(levels), 3.8), squeeze=False)
        fig.suptitle(f"{title} — {setting_name}")
        return fig, axes[0]

    def save(fig, name):
        fig.tight_layout()
        path = out / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)

    fig, axes = figure("Learning curves (eval return, mean ± std over seeds)")
    for ax, lv in zip(axes, levels):
        for m in ALL_METHODS:
            runs = ix.get(m, lv)
            if not runs:
                continue
            steps = sorted({e["env_step"] for r in runs for e in r.evals})
            table = np.array([[next((e["mean_return"] for e in r.evals if e["env_step"] == s), np.nan)
                               for s in steps] for r in runs])
            mean, std = np.nanmean(table, axis=0), np.nanstd(table, axis=0)
            ax.plot(steps, mean, label=f"{m} ({len(runs)})")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.15)
        ax.set_title(lv)
        ax.set_xlabel("env step")
        ax.set_ylabel("eval return")
        if ax.lines:
            ax.legend(fontsize=7)
    save(fig, "learning_curves")

    def series_plot(title, name, methods, column, log):
        fig, axes = figure(title)
        for ax, lv in zip(axes, levels):
            for m in methods:
                runs = ix.get(m, lv)
                if not runs:
                    continue
                r = runs[0]
                data = getattr(r, column)
                if len(data) == 0:
                    continue
                window = max(len(data) // 200, 1)
                ax.plot(smooth(data[:, 0], window), smooth(data[:, 1], window),
                        label=f"{m} (s{r.seed})")
            ax.set_title(lv)
            ax.set_xlabel("env step")
            if log and ax.lines:
                ax.set_yscale("log")
            if ax.lines:
                ax.legend(fontsize=7)
        save(fig, name)

    series_plot("lambda_t (moving average)", "lambda", ("bagsac", "threshold", "linear", "bagsac-state"),
                "lam", False)
    series_plot("Ensemble disagreement u_t (log scale, moving average)", "disagreement",
                ("gsac", "bagsac", "threshold", "bagsac-state"), "u", True)
    series_plot("lambda_t: ensemble target obs vs state", "target_lambda", ("bagsac", "bagsac-state"),
                "lam", False)
    return paths


# ----------------------------------------------------------------------------- main


def report(runs_dir: Path, out: Path, plots: bool = True, partial: bool = False) -> str:
    runs = load_runs(runs_dir, partial)
    out.mkdir(parents=True, exist_ok=True)
    if not runs:
        text = f"No runs with evaluations under {runs_dir}.\n"
        (out / "report.md").write_text(text)
        return text
    by_setting: dict[tuple[str, int, int, int], list[Run]] = defaultdict(list)
    for r in runs:
        by_setting[r.setting].append(r)
    parts = [f"# Report: {len(runs)} runs under {runs_dir}\n"]
    for (env_id, steps, every, episodes), setting_runs in sorted(by_setting.items()):
        name = f"{env_id}, {steps} steps, eval every {every} steps on {episodes} episodes"
        tag = f"{env_id}-{steps}-ev{every}x{episodes}"
        ix = Index(setting_runs)
        levels = [lv for lv in PAPER_LEVELS]
        methods = [m for m in ALL_METHODS]
        tables = [main_table(ix, methods, levels)]
        tables += [multiseed_table(ix, methods, lv) for lv in levels]
        tables.append(per_level_table(
            "Collision rate (last-5 evals)", ix, methods, levels,
            lambda rs: fmt(None if mean_last(rs, "collision_rate") is None
                           else 100 * mean_last(rs, "collision_rate"), 1, "%")))
        tables.append(per_level_table(
            "Steps with lambda_t > lambda_min + 0.01 (count, % of the run; mean over seeds)", ix,
            [m for m in methods if m != "sac"], levels, lambda_activity))
        tables.append(per_level_table("Driving: mean speed, collision rate, mean |jerk| (last-5 evals)",
                                      ix, methods, levels, driving_cell))
        tables += ablation_tables(ix)
        parts.append(f"## {name}\n")
        if ix.repeats:
            parts.append(f"Older repeats of a cell and seed left out: {', '.join(sorted(ix.repeats))}\n")
        setting_dir = out / tag
        setting_dir.mkdir(parents=True, exist_ok=True)
        for i, table in enumerate(tables):
            parts.append(table.markdown())
            slug = "".join(c if c.isalnum() else "_" for c in table.title.lower()).strip("_")[:60]
            table.write_csv(setting_dir / f"{i:02d}_{slug}.csv")
        if plots:
            for path in plot_all(ix, levels, name, setting_dir):
                parts.append(f"![{path.stem}]({path.relative_to(out)})\n")
    text = "\n".join(parts)
    (out / "report.md").write_text(text)
    return text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m experiments.report", description=__doc__)
    parser.add_argument("--runs-dir", type=Path, default=Path("runs"))
    parser.add_argument("--out", type=Path, default=None, help="default: <runs-dir>/report")
    parser.add_argument("--no-plots", action="store_true")
    parser.add_argument("--partial", action="store_true", help="include unfinished runs")
    args = parser.parse_args(argv)
    out = args.out or args.runs_dir / "report"
    print(report(args.runs_dir, out, plots=not args.no_plots, partial=args.partial))
    print(f"(written to {out}/report.md, CSVs and PNGs beside it)")


if __name__ == "__main__":
    main()
