"""The report's per-cell statistics on hand-computed seeds."""

import numpy as np
import pytest

from experiments.stats import CellStats, cell_stats, ranking_note


def test_mean_cv_worst_and_iqm_of_five_seeds():
    c = cell_stats([100.0, 120.0, 140.0, 160.0, 10.0])
    assert c.n == 5 and c.mean == pytest.approx(106.0) and c.worst == 10.0
    assert c.cv == pytest.approx(np.std([100, 120, 140, 160, 10]) / 106.0)
    assert c.iqm == pytest.approx((100 + 120 + 140) / 3)  # the lowest and highest seed trimmed
    assert 10.0 <= c.low < c.mean < c.high <= 160.0
    assert cell_stats([100.0, 120.0, 140.0, 160.0, 10.0]) == c  # the bootstrap is seeded


def test_one_seed_has_no_interval_and_no_seed_no_cell():
    c = cell_stats([42.0])
    assert (c.n, c.mean, c.cv, c.low, c.high, c.iqm) == (1, 42.0, None, None, None, 42.0)
    assert cell_stats([]) is None and cell_stats([None, float("nan")]) is None


def test_only_separated_intervals_are_ranked():
    cells = {"a": CellStats(3, 130, 0.03, 125, 126, 134, 130),
             "b": CellStats(3, 120, 0.05, 110, 111, 127, 120),
             "c": CellStats(3, 80, 0.2, 60, 61, 95, 80)}
    assert ranking_note(cells) == ("Intervals separate: a > c, b > c. "
                                   "Intervals overlap, not ranked: a / b.")
    assert cells["a"].overlaps(cells["b"]) and not cells["b"].overlaps(cells["c"])


def test_trace_bins_pool_every_seed_into_median_and_p10_p90():
    from types import SimpleNamespace

    from experiments.plots import BINS, binned

    steps = np.arange(1000, dtype=float)
    seeds = [SimpleNamespace(column=lambda name, k=k: np.stack([steps, steps % 10 + k], axis=1))
             for k in (0.0, 100.0)]
    x, median, p10, p90 = binned(seeds, "u", total_steps=1000)
    assert len(x) == BINS and x[0] == pytest.approx(5.0)  # 10-step bins, centred
    both = np.concatenate([np.arange(10.0), np.arange(10.0) + 100])
    assert median[0] == pytest.approx(np.median(both))  # both seeds in one bin
    assert (p10[0], p90[0]) == pytest.approx(tuple(np.percentile(both, (10, 90))))
    assert binned([SimpleNamespace(column=lambda name: np.empty((0, 2)))], "u", 1000) is None
