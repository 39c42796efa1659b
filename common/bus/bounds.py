"""The values a run's messages may carry: what a receiver checks before it trusts a payload
(common.bus.wire.Schemas). The limits come from the env and the method; the caller resolves
them (services.schemas.value_bounds), so the transport never imports the simulator."""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.config import RunConfig

COUNT = (0.0, math.inf)


@dataclass(frozen=True)
class ValueBounds:
    """Closed intervals of a run's values, by the bound names of common.algo.transitions."""

    observation: float  # |feature| of an observation or history row
    state: float  # |feature| of the clean state
    reward: tuple[float, float]
    lam: tuple[float, float]  # every lambda_t the run's schedule can produce
    action: tuple[float, float] = (-1.0, 1.0)
    env_index: tuple[float, float] = (0.0, 0.0)  # which env of its actor a row is from

    def interval(self, name: str) -> tuple[float, float]:
        """The interval a bound name stands for."""
        symmetric = {"observation": self.observation, "state": self.state}
        if name in symmetric:
            return -symmetric[name], symmetric[name]
        fixed = {"reward": self.reward, "action": self.action, "flag": (0.0, 1.0), "count": COUNT,
                 "env_index": self.env_index}
        return fixed[name]


def actor_share(cfg: RunConfig) -> int:
    """The most env steps one actor may supply: actor_share x total_steps / actors (so also
    the largest row offset, `seq`, its batches may claim)."""
    return math.ceil(cfg.cluster.actor_share * cfg.train.total_steps / cfg.cluster.actors)
