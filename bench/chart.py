"""The bar chart of a `make bench` result: one panel per section that was run."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

PATH_COLOURS = {"reference": "#9e9e9e", "autograd": "#98df8a", "manual": "#2ca02c",
                "compiled": "#1b5e20"}


def _bars(ax, labels: list[str], values: list[float], colours: list[str]) -> None:
    bars = ax.bar(labels, values, color=colours)
    ax.bar_label(bars, fmt="%.1f", fontsize=8)
    ax.tick_params(axis="x", labelsize=7, rotation=35)
    for label in ax.get_xticklabels():
        label.set_horizontalalignment("right")


def draw(result: dict, path: Path) -> None:
    """Write `path` (PNG): sim speed-ups, update rates, cluster throughput against its limit."""
    panels = [name for name in ("sim", "update", "throughput") if name in result]
    if not panels:
        return
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.2), squeeze=False)
    for ax, name in zip(axes[0], panels):
        data = result[name]
        if name == "sim":
            labels, values, colours = [], [], []
            for env_id, row in data.items():
                series = [("stock", "stock_steps_per_s", "#9e9e9e"),
                          ("numpy", "numpy_steps_per_s", "#9ecae1"),
                          ("compiled", "accelerated_steps_per_s", "#1f77b4"),
                          ("EnvPool", "peer_steps_per_s", "#ff7f0e")]
                for name, key, colour in series:
                    if key in row:
                        labels.append(f"{env_id}\n{name}")
                        values.append(row[key])
                        colours.append(colour)
            _bars(ax, labels, values, colours)
            ax.set_yscale("log")
            ax.set_title("Simulation: stock, numpy, compiled; EnvPool as the peer")
            ax.set_ylabel("env steps/s (log scale)")
        elif name == "update":
            labels, values, colours = [], [], []
            for method, row in data.items():
                for update_path, path_row in row["paths"].items():
                    labels.append(f"{method}\n{update_path}")
                    values.append(path_row["updates_per_s"])
                    colours.append(PATH_COLOURS[update_path])
                labels.append(f"{method}\ncompute bound")
                values.append(1e3 / row["compute_bound_ms"])
                colours.append("#d9d9d9")
            _bars(ax, labels, values, colours)
            ax.set_title("GSAC update, batch 256, one thread")
            ax.set_ylabel("updates/s")
        else:
            labels, values, colours = [], [], []
            for env_id, row in data.items():
                for mode, colour in (("serial", "#9e9e9e"), ("cluster-1", "#ff7f0e"),
                                     ("cluster-2", "#d62728")):
                    labels.append(f"{env_id}\n{mode}")
                    values.append(row[mode]["env_steps_per_s"])
                    colours.append(colour)
                labels.append(f"{env_id}\nlimit")
                values.append(row["limit_env_steps_per_s"])
                colours.append("#d9d9d9")
            _bars(ax, labels, values, colours)
            ax.set_title("Training throughput (accelerated env)")
            ax.set_ylabel("env steps/s")
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"make bench on {result['machine']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
