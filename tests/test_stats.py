"""The report's per-cell statistics on hand-computed seeds."""

import numpy as np
import pytest

from experiments.stats import (
    CellStats,
    cell_stats,
    holm,
    interval_text,
    pairwise,
    probability_of_improvement,
    ranking_note,
    seeds_for_gap,
)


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


def test_below_five_seeds_the_interval_is_their_range_and_says_so():
    three = cell_stats([60.0, 90.0, 75.0])
    assert (three.low, three.high, three.interval_kind) == (60.0, 90.0, "range")
    assert interval_text(three) == "[60.0, 90.0] range, n=3"
    five = cell_stats([60.0, 90.0, 75.0, 80.0, 70.0])
    assert five.interval_kind == "95% bootstrap" and 60.0 < five.low < five.high < 90.0
    assert interval_text(five).endswith("95% bootstrap, n=5")
    assert interval_text(cell_stats([1.0])) == interval_text(None) == "n/a"


def test_probability_of_improvement_counts_seed_pairs_and_ties_half():
    assert probability_of_improvement([3.0, 1.0], [2.0, 1.0]) == pytest.approx((1 + 1 + 0 + 0.5) / 4)
    assert probability_of_improvement([5.0], [5.0]) == 0.5


def test_holm_steps_down_and_keeps_the_input_order():
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.001]) == pytest.approx([0.5, 0.002])
    assert holm([0.6, 0.9]) == [1.0, 1.0] and holm([0.2, 0.9]) == pytest.approx([0.4, 0.9])  # capped at 1, monotone


def test_pairs_are_called_different_only_after_the_correction():
    apart = {"a": [10.0, 11.0, 12.0, 13.0, 14.0], "b": [20.0, 21.0, 22.0, 23.0, 24.0]}
    (pair,) = pairwise(apart)
    assert (pair.a, pair.b, pair.n_a, pair.n_b, pair.p_improve) == ("a", "b", 5, 5, 0.0)
    assert pair.p_value == pytest.approx(2 / 252) and pair.different  # exact: 2 of C(10, 5)
    # three seeds each cannot be told apart at 0.05: the exact test's smallest p is 2/20
    (three,) = pairwise({k: v[:3] for k, v in apart.items()})
    assert three.p_value == pytest.approx(0.1) and not three.different
    # the same separated pair among six others: Holm multiplies its p by the seven pairs
    crowd = dict(apart, **{f"m{i}": [15.0 + i, 16.0, 17.0, 18.0, 19.0] for i in range(2)})
    first = next(p for p in pairwise(crowd) if (p.a, p.b) == ("a", "b"))
    assert first.p_holm == pytest.approx(6 * 2 / 252) and first.different
    assert "c" not in {p.a for p in pairwise({"c": [1.0], **apart})}  # one seed: no pair


def test_seeds_for_a_gap_is_the_two_sample_normal_approximation():
    # 2 (1.96 + 0.8416)^2 (18.5 / 10)^2 = 53.7: the committed severe spread asks for 54 seeds
    assert seeds_for_gap(18.5, 10.0) == 54
    assert seeds_for_gap(10.0, 10.0) == 16 and seeds_for_gap(20.0, 10.0) == 63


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
