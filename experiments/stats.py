"""Per-cell statistics over seeds, as the paper reports them and as RL evaluation should:
the mean, the coefficient of variation and the worst seed (the paper's), an interval of the
mean and the interquartile mean (Agarwal et al. 2021), and between two cells the probability
of improvement with a test corrected for the number of pairs compared, from scipy.

One cell is one task (a method at a level), so the stratified bootstrap over tasks reduces to
resampling its seeds. Below BOOTSTRAP_FROM seeds a percentile bootstrap is no more than the
seeds' range (with 3 it covers the mean about 75% of the time), so the interval is the range
and is labelled so; from BOOTSTRAP_FROM seeds on it is the 95% percentile bootstrap. With 3
seeds the IQM is their mean (nothing is trimmed). Two cells whose intervals overlap are not
ranked; two methods are called different only where the Holm-corrected Mann-Whitney test says
so (`pairwise`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
FAMILY_ALPHA = 0.05  # the family-wise error rate of the pairwise tests at one level (Holm)
BOOTSTRAP_FROM = 5  # seeds from which the interval is a bootstrap, below it their range
RESAMPLES = 10_000
SEED = 0  # the bootstrap's own generator: a report is the same every time it is made


@dataclass(frozen=True)
class CellStats:
    """Statistics of one cell's per-seed scores."""

    n: int
    mean: float
    cv: float | None  # std / |mean| (population std, as the paper's CV); None for one seed
    worst: float
    low: float | None  # the 95% interval of the mean; None for one seed
    high: float | None
    iqm: float  # the mean of the middle 50% of seeds (trimmed 25% each side)

    @property
    def interval_kind(self) -> str | None:
        """What [low, high] is: the seeds' range, or the 95% percentile bootstrap (None: none)."""
        if self.low is None:
            return None
        return "95% bootstrap" if self.n >= BOOTSTRAP_FROM else "range"

    def overlaps(self, other: "CellStats") -> bool:
        """Whether the two intervals overlap (cells without one always do)."""
        if None in (self.low, self.high, other.low, other.high):
            return True
        return self.low <= other.high and other.low <= self.high


def cell_stats(scores: list[float]) -> CellStats | None:
    """The statistics of per-seed scores (None when there are none)."""
    x = np.asarray([s for s in scores if s is not None and np.isfinite(s)], dtype=float)
    if x.size == 0:
        return None
    mean = float(x.mean())
    iqm = float(stats.trim_mean(x, 0.25))
    if x.size == 1:
        return CellStats(1, mean, None, mean, None, None, iqm)
    if x.size < BOOTSTRAP_FROM:
        low, high = float(x.min()), float(x.max())
    else:
        interval = stats.bootstrap((x,), np.mean, confidence_level=CONFIDENCE, method="percentile",
                                   n_resamples=RESAMPLES,
                                   rng=np.random.default_rng(SEED)).confidence_interval
        low, high = float(interval.low), float(interval.high)
    cv = float(x.std() / abs(mean)) if mean else None
    return CellStats(int(x.size), mean, cv, float(x.min()), low, high, iqm)


def interval_text(c: CellStats | None) -> str:
    """`[low, high] range, n=3` or `[low, high] 95% bootstrap, n=10`; n/a without one."""
    if c is None or c.low is None:
        return "n/a"
    return f"[{c.low:.1f}, {c.high:.1f}] {c.interval_kind}, n={c.n}"


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) of Agarwal et al. 2021 for one task: the share of seed pairs (x_i, y_j) with
    x_i > y_j, ties counting half (the Mann-Whitney U over n_x n_y)."""
    x, y = np.asarray(x, dtype=float)[:, None], np.asarray(y, dtype=float)[None, :]
    return float(np.mean((x > y) + 0.5 * (x == y)))


@dataclass(frozen=True)
class Pair:
    """Method a against method b at one level."""

    a: str
    b: str
    n_a: int
    n_b: int
    p_improve: float  # P(a > b)
    low: float  # its 95% interval, a stratified bootstrap (each method's seeds resampled)
    high: float
    p_value: float  # two-sided exact Mann-Whitney U test of a and b's scores
    p_holm: float  # p_value after Holm's correction over the level's pairs
    different: bool  # p_holm < FAMILY_ALPHA


def holm(p_values: list[float]) -> list[float]:
    """Holm's step-down adjusted p-values, in the input's order."""
    order = np.argsort(p_values, kind="stable")
    m, adjusted, running = len(p_values), [0.0] * len(p_values), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p_values[i]))
        adjusted[i] = running
    return adjusted


def pairwise(scores: dict[str, list[float]]) -> list[Pair]:
    """Every pair of the methods with two seeds or more, in the given order: P(a > b) with its
    bootstrap interval, and a Mann-Whitney test Holm-corrected over all the pairs."""
    names = [m for m, v in scores.items() if len(v) >= 2]
    raw = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            x, y = np.asarray(scores[a], dtype=float), np.asarray(scores[b], dtype=float)
            boot = stats.bootstrap((x, y), probability_of_improvement, paired=False,
                                   vectorized=False, confidence_level=CONFIDENCE,
                                   method="percentile", n_resamples=2_000,
                                   rng=np.random.default_rng(SEED)).confidence_interval
            test = stats.mannwhitneyu(x, y, alternative="two-sided", method="auto")
            raw.append((a, b, x.size, y.size, probability_of_improvement(x, y),
                        float(boot.low), float(boot.high), float(test.pvalue)))
    adjusted = holm([r[-1] for r in raw])
    return [Pair(*r, p, p < FAMILY_ALPHA) for r, p in zip(raw, adjusted)]


def seeds_for_gap(std: float, gap: float, alpha: float = FAMILY_ALPHA, power: float = 0.8) -> int:
    """Seeds per method for a two-sided two-sample t-test to find a true difference of `gap`
    with probability `power`, when each method's seeds spread with `std` (the normal
    approximation, n = 2 (z_(1-alpha/2) + z_power)^2 std^2 / gap^2, rounded up)."""
    z = stats.norm.ppf(1 - alpha / 2) + stats.norm.ppf(power)
    return int(np.ceil(2 * (z * std / gap) ** 2))


def ranking_note(cells: dict[str, CellStats]) -> str:
    """Which methods' intervals separate them (higher mean first), and which overlap and so
    are not ranked."""
    names = sorted(cells, key=lambda m: -cells[m].mean)
    separated, overlapping = [], []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if cells[a].overlaps(cells[b]):
                overlapping.append(f"{a} / {b}")
            else:
                separated.append(f"{a} > {b}")
    parts = []
    if separated:
        parts.append("Intervals separate: " + ", ".join(separated) + ".")
    if overlapping:
        parts.append("Intervals overlap, not ranked: " + ", ".join(overlapping) + ".")
    return " ".join(parts)
