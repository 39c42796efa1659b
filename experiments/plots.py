"""The report's figures (experiments.report): learning curves, λ_t and u_t over training, λ_t
and u_t around the onsets of blind spells, and eval collision rates; PNGs, panels without
data left out."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from experiments.runs import LAST_N, Run
from experiments.tables import Index, seeds_text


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
