"""Rate control: the one rule tying updates to inserted env steps, used by the serial
trainer, the learner and the actors (the role of Acme's `SampleToInsertRatio`).

After `learning_starts` transitions the learner owes `updates_per_step` updates per inserted
transition: `target(inserted) = floor(updates_per_step x (inserted - learning_starts + 1))`.
Its inverse says how many inserted transitions a number of updates has consumed, so an actor
can tell how far the learner lags behind what was inserted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.config import RunConfig


@dataclass(frozen=True)
class UpdateRatio:
    """updates = floor(updates_per_step x (inserted - learning_starts + 1)), 0 before."""

    updates_per_step: float
    learning_starts: int

    @classmethod
    def of(cls, cfg: RunConfig) -> "UpdateRatio":
        return cls(cfg.train.updates_per_step, cfg.sac.learning_starts)

    def target_updates(self, inserted: int) -> int:
        """Updates due once `inserted` transitions are in the replay."""
        ready = inserted - self.learning_starts + 1
        return math.floor(self.updates_per_step * ready + 1e-9) if ready > 0 else 0

    def consumed(self, updates: int) -> float:
        """Inserted transitions that `updates` updates account for (the target's inverse)."""
        return self.learning_starts - 1 + updates / self.updates_per_step

    def backlog(self, inserted: int, updates: int) -> float:
        """Inserted transitions the learner has not yet caught up with (<= 0: none)."""
        return inserted - self.consumed(updates)

    def ratio(self, inserted: int, updates: int) -> float:
        """Updates per env step since learning started (the configured ratio once caught up)."""
        return updates / max(inserted - self.learning_starts + 1, 1)
