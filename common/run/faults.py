"""What makes a run fail, loudly: a non-finite loss or weight, lambda_t no longer arriving while
an ensemble is expected, or no progress for too long. `RunFailed` carries the one-line reason
that ends up on the console and in `summary.json` (status "failed")."""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping

import torch


class RunFailed(RuntimeError):
    """The run cannot go on; str(exc) is the reason, one line."""


def check_finite_losses(losses: Mapping[str, float], updates: int) -> None:
    """Raise RunFailed naming the first non-finite value of an update's losses."""
    for name, value in losses.items():
        if not math.isfinite(value):
            raise RunFailed(f"non-finite {name} ({value}) at update {updates}")


def check_finite_weights(named: Iterable[tuple[str, torch.Tensor]], updates: int) -> None:
    """Raise RunFailed naming the first parameter that holds a NaN or an infinity."""
    for name, tensor in named:
        if not bool(torch.isfinite(tensor).all()):
            raise RunFailed(f"non-finite weights in {name} at update {updates}")


class Watchdog:
    """Fails a run that stops moving: no new env step or update for `stall_s` seconds, or no
    lambda_t for `lambda_s` seconds while the run expects one from the ensemble (counted from
    the first env step at the latest: before it, the ensemble has nothing to score)."""

    def __init__(self, stall_s: float, lambda_s: float, expects_lambda: bool):
        self.stall_s, self.lambda_s, self.expects_lambda = stall_s, lambda_s, expects_lambda
        now = time.monotonic()
        self.last_move, self.last_lambda = now, now
        self.counts = (0, 0)
        self.lambda_seen = False

    def moved(self, env_steps: int, updates: int) -> None:
        if self.counts[0] == 0 and env_steps > 0 and not self.lambda_seen:
            self.last_lambda = time.monotonic()
        if (env_steps, updates) != self.counts:
            self.counts, self.last_move = (env_steps, updates), time.monotonic()

    def lambda_arrived(self) -> None:
        self.last_lambda, self.lambda_seen = time.monotonic(), True

    def check(self, training: bool, waiting_for: str) -> None:
        """Raise RunFailed when a timeout has passed; `waiting_for` says what the run lacks."""
        if not training:
            return
        now = time.monotonic()
        if self.expects_lambda and self.counts[0] > 0 and now - self.last_lambda > self.lambda_s:
            raise RunFailed(f"no lambda from the ensemble for {now - self.last_lambda:.0f} s "
                            f"(cluster.lambda_timeout_s={self.lambda_s:g}): is the ensemble down?")
        if now - self.last_move > self.stall_s:
            raise RunFailed(f"no progress for {now - self.last_move:.0f} s at env step "
                            f"{self.counts[0]}, update {self.counts[1]} "
                            f"(cluster.stall_timeout_s={self.stall_s:g}){waiting_for}")
