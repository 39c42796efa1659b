"""How fast lambda_t falls to lambda_min after the warmup: the paper's "collapse within ~3K
steps" (Sec. 4.4), from a run's full lambda trace (an export stores the figures it computed
from the full trace; an older export's are recomputed from its evenly spaced rows).

`first_at_min`: the first env step from the warmup's end with lambda_t <= lambda_min + 0.01.
`settled`: the first env step from the warmup's end where lambda_t is active (above lambda_min
+ 0.01) on under 10% of the next WINDOW steps, i.e. where it stays down rather than touching
lambda_min once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.config import GuidanceConfig

ACTIVE_MARGIN = 0.01  # lambda_t counts as active above lambda_min + this
WINDOW = 1_000  # env steps
SETTLED_SHARE = 0.10
CALIBRATED = ("adaptive", "threshold", "per-row")  # schedules with a warmup calibration


@dataclass(frozen=True)
class Collapse:
    warmup: int  # W
    active_share: float  # of the whole run's step records (the paper's 5.6% counts the warmup)
    active_after: float  # of the records after the warmup
    first_at_min: int | None  # env steps after W to the first lambda_t at lambda_min (None: never)
    settled: int | None  # env steps after W to where it stays down (None: never)


def collapse(lambda_trace: np.ndarray, g: GuidanceConfig) -> Collapse | None:
    """The collapse figures of an (n, 2) trace of env_step, lambda_t under a calibrated schedule
    (None for other schedules, or without records after the warmup)."""
    if len(lambda_trace) == 0 or g.mode not in CALIBRATED:
        return None
    steps, lam = lambda_trace[:, 0], lambda_trace[:, 1]
    active = lam > g.lambda_min + ACTIVE_MARGIN
    after = steps >= g.warmup_steps
    if not after.any():
        return None
    down = np.flatnonzero(after & ~active)
    first = int(steps[down[0]] - g.warmup_steps) if down.size else None
    starts = np.flatnonzero(after & (steps + WINDOW <= steps[-1] + 1))
    ends = np.searchsorted(steps, steps[starts] + WINDOW)
    cumulative = np.concatenate([[0], np.cumsum(active)])
    shares = (cumulative[ends] - cumulative[starts]) / np.maximum(ends - starts, 1)
    low = np.flatnonzero(shares < SETTLED_SHARE)
    settled = int(steps[starts[low[0]]] - g.warmup_steps) if low.size else None
    return Collapse(g.warmup_steps, float(active.mean()), float(active[after].mean()), first,
                    settled)
