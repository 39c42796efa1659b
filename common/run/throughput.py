"""Env steps and updates per second over a sliding window: what `throughput/env_steps_per_s`
and `throughput/updates_per_s` mean wherever they are logged, serial or cluster."""

from __future__ import annotations

WINDOW_S = 2.0  # the rates cover at least this many seconds of training


class Throughput:
    """Rates over the last window of at least WINDOW_S seconds of training time."""

    def __init__(self, now: float, env_steps: int = 0, updates: int = 0):
        self.start = (now, env_steps, updates)
        self.rates = (0.0, 0.0)

    def update(self, now: float, env_steps: int, updates: int) -> bool:
        """Close the window when it is long enough; True when `rates` are new."""
        t0, steps0, updates0 = self.start
        if now - t0 < WINDOW_S:
            return False
        self.rates = ((env_steps - steps0) / (now - t0), (updates - updates0) / (now - t0))
        self.start = (now, env_steps, updates)
        return True
