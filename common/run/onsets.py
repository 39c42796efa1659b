"""Blind-spell onsets (occlusion mode blackout): u_t and lambda_t aligned to the step at which
each blind spell starts, per env, averaged over the run's onsets after the warmup of W env
steps. It answers "does lambda_t rise when a blind spell starts?".

An onset is a row whose o_t is blind while the row before it, of the same env, was not. Its
window is the BEFORE rows before it and the AFTER rows from it, in that env's order; the
pre-onset rows may reach back into the env's previous episode. The ensemble service (or the
serial trainer) feeds every row it scores and writes `onsets.json` into the run directory.
"""

from __future__ import annotations

import json
import math
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

BEFORE, AFTER = 10, 30
FILE = "onsets.json"
SERIES = ("lambda", "log10_u")


class OnsetProfile:
    """Sums of lambda_t and log10 u_t at each offset -BEFORE..AFTER from the onsets seen."""

    def __init__(self, before: int = BEFORE, after: int = AFTER):
        self.before, self.after = before, after
        self.width = before + after + 1
        self.sums = {name: np.zeros(self.width) for name in SERIES}
        self.onsets = 0  # complete windows summed
        self.recent: dict[str, deque[tuple[float, float]]] = {}  # per env: its last rows
        self.was_blind: dict[str, bool] = {}
        self.open: dict[str, list[list[tuple[float, float]]]] = {}  # per env: windows filling

    def add(self, env: str, blind: bool, u: float, lam: float, counted: bool) -> None:
        """One scored row of `env`, in that env's order; an onset at it opens a window only
        when `counted` (past the warmup) and BEFORE rows of the env precede it."""
        value = (float(lam), math.log10(u) if u > 0 else float("nan"))
        recent = self.recent.setdefault(env, deque(maxlen=self.before))
        windows = self.open.setdefault(env, [])
        if blind and not self.was_blind.get(env, False) and counted and len(recent) == self.before:
            windows.append(list(recent))
        for window in windows:
            window.append(value)
        for window in [w for w in windows if len(w) == self.width]:
            values = np.asarray(window)
            for k, name in enumerate(SERIES):
                self.sums[name] += values[:, k]
            self.onsets += 1
            windows.remove(window)
        recent.append(value)
        self.was_blind[env] = blind

    def result(self) -> dict[str, Any]:
        """offsets, the mean of each series at each offset (None before any onset), onsets."""
        means = {name: (self.sums[name] / self.onsets).tolist() if self.onsets else None
                 for name in SERIES}
        return {"offsets": list(range(-self.before, self.after + 1)), **means,
                "onsets": self.onsets}

    def write(self, run_dir: Path) -> None:
        (run_dir / FILE).write_text(json.dumps(self.result(), indent=1) + "\n")

    def state_dict(self) -> dict:
        return {"sums": {k: v.tolist() for k, v in self.sums.items()}, "onsets": self.onsets,
                "recent": {k: list(v) for k, v in self.recent.items()},
                "was_blind": dict(self.was_blind), "open": self.open}

    def load_state_dict(self, state: dict) -> None:
        self.sums = {k: np.asarray(v, dtype=np.float64) for k, v in state["sums"].items()}
        self.onsets = state["onsets"]
        self.recent = {k: deque((tuple(x) for x in v), maxlen=self.before)
                       for k, v in state["recent"].items()}
        self.was_blind = dict(state["was_blind"])
        self.open = {k: [[tuple(x) for x in w] for w in v] for k, v in state["open"].items()}
