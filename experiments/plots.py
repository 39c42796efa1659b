"""The report's figures (experiments.report): learning curves, λ_t and u_t over training, λ_t
and u_t around the onsets of blind spells, eval collision rates and each level's final scores
(a forest plot); PNGs, panels without data left out, one colour per method in every figure."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from experiments.runs import LAST_N, Run
from experiments.stats import cell_stats
from experiments.tables import Index, seeds_text

# method, label, x, y, band
Series = list[tuple[str, str, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]]
# one colour per method preset, the same in every figure (matplotlib's tab10 and tab20)
METHOD_COLOURS = {"sac": "#7f7f7f", "gru-sac": "#bcbd22", "fixed": "#1f77b4", "gsac": "#ff7f0e",
                  "linear": "#9467bd", "threshold": "#8c564b", "bagsac": "#2ca02c",
                  "bagsac-state": "#d62728", "bagsac-row": "#17becf"}
OTHER_COLOUR = "#000000"  # a method outside the presets
LEVEL_COLOURS = {"mild": "#c6dbef", "moderate": "#6baed6", "severe": "#08519c",
                 "blackout": "#fd8d3c", "markov": "#a1d99b"}


def colour(method: str) -> str:
    return METHOD_COLOURS.get(method, OTHER_COLOUR)


def learning_curves(ix: Index, level: str) -> Series:
    """Each method's eval return over training: the mean over seeds, its band the seeds' range."""
    series = []
    for m in ix.methods:
        runs = ix.get(m, level)
        if not runs:
            continue
        steps = sorted({e["env_step"] for r in runs for e in r.evals})
        by_step = [{e["env_step"]: e["mean_return"] for e in r.evals} for r in runs]
        table = np.array([[row.get(s, np.nan) for s in steps] for row in by_step], dtype=float)
        series.append((m, f"{m} ({seeds_text(len(runs))})", np.asarray(steps, dtype=float),
                       np.nanmean(table, axis=0),
                       (np.nanmin(table, axis=0), np.nanmax(table, axis=0))))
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
            series.append((m, f"{m} ({seeds_text(len(runs))})", x, median, (p10, p90)))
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
        bars = ax.bar(xs, [np.mean(v) for v in cells.values()], width, label=lv,
                      color=LEVEL_COLOURS.get(lv), edgecolor=[colour(m) for m in cells], lw=1.5)
        for x, v in zip(xs, cells.values()):
            ax.plot([x] * len(v), v, "o", ms=3, color=bars.patches[0].get_facecolor(), mec="black", mew=0.4)
    ax.set_xticks(range(len(methods)), methods, rotation=20)
    for label in ax.get_xticklabels():
        label.set_color(colour(label.get_text()))
    ax.set_xlabel("method")
    ax.set_ylabel(f"collision rate (% of {episodes} episodes, last {LAST_N} evals)")
    # outside the axes and below their x-label: the figure's layout keeps room for it
    fig.legend(title="POMDP level", fontsize=8, loc="outside lower center", ncol=len(per_level),
               frameon=False)
    return fig


def forest_figure(ix: Index, levels, title: str):
    """Each level's final scores: per method the mean of its seeds' last-5 eval average, its
    interval (the seeds' range below 5 seeds, a 95% bootstrap from 5) and the seeds behind it;
    one panel per level with runs (None when none has)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = {lv: {m: cell_stats([r.score for r in ix.get(m, lv)]) for m in ix.methods}
             for lv in levels}
    cells = {lv: {m: c for m, c in row.items() if c is not None} for lv, row in cells.items()}
    cells = {lv: row for lv, row in cells.items() if row}
    if not cells:
        return None
    height = 1.2 + 0.4 * max(len(row) for row in cells.values())
    fig, axes = plt.subplots(1, len(cells), figsize=(max(4.5 * len(cells), 6), height),
                             squeeze=False, layout="constrained")
    fig.suptitle(title)
    for ax, (lv, row) in zip(axes[0], cells.items()):
        for y, (m, c) in enumerate(reversed(row.items())):
            if c.low is not None:
                ax.plot([c.low, c.high], [y, y], color=colour(m), lw=2)
            ax.plot(c.mean, y, "o", color=colour(m), mec="black", mew=0.5)
            kind = f", {c.interval_kind}" if c.interval_kind else ""
            ax.annotate(f"n={c.n}{kind}", (c.high if c.high is not None else c.mean, y),
                        xytext=(4, 0), textcoords="offset points", va="center", fontsize=7)
        ax.set_yticks(range(len(row)), list(reversed(row)))
        for label in ax.get_yticklabels():
            label.set_color(colour(label.get_text()))
        ax.set_title(f"POMDP level: {lv}")
        ax.set_xlabel(f"eval return (reward, last-{LAST_N} eval average)")
        ax.margins(x=0.25)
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
            line, = ax.plot(x, values.mean(axis=0), color=colour(m),
                            label=f"{m} ({seeds_text(len(runs))}, "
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
        for method, label, x, y, band in series:
            line, = ax.plot(x, y, label=label, color=colour(method))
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
        (f"Learning curves, mean over seeds, band: the seeds' range\n{setting_name}",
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
    drawers = [(name, lambda t=title, p=panels, y=ylabel, lg=log: figure(t, p(), y, lg))
               for title, panels, ylabel, name, log in plots]
    drawers += [
        ("onsets", lambda: onset_figure(ix, "Around the onset of a blind spell, after the warmup: "
                                            f"mean over onsets, then over seeds\n{setting_name}")),
        ("final_scores", lambda: forest_figure(
            ix, levels, f"Final scores: mean over seeds and its interval\n{setting_name}")),
        ("collision_rate", lambda: collision_bars(
            ix, levels, f"Eval collision rate, mean over seeds and each seed\n{setting_name}",
            episodes)),
    ]
    done = []
    for name, draw in drawers:
        ix.take_used()
        fig = draw()
        drawn = ix.take_used()
        if fig is not None:
            fig.savefig(out / f"{name}.png", dpi=110)
            plt.close(fig)
            done.append((out / f"{name}.png", drawn))
    return done
