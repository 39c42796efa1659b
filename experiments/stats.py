"""Per-cell statistics over seeds, as the paper reports them and as RL evaluation should:
the mean, the coefficient of variation and the worst seed (the paper's), a 95% bootstrap
interval of the mean and the interquartile mean (Agarwal et al. 2021), from scipy.

One cell is one task (a method at a level), so the stratified bootstrap over tasks reduces to
resampling its seeds. With 3 seeds the percentile interval is the range of the seeds and
the IQM is their mean (nothing is trimmed): both say more from 5 seeds on. Two cells whose
intervals overlap are not ranked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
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
    interval = stats.bootstrap((x,), np.mean, confidence_level=CONFIDENCE, method="percentile",
                               n_resamples=RESAMPLES, rng=np.random.default_rng(SEED)).confidence_interval
    cv = float(x.std() / abs(mean)) if mean else None
    return CellStats(int(x.size), mean, cv, float(x.min()), float(interval.low),
                     float(interval.high), iqm)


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
