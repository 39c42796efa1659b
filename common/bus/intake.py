"""Transition batches as the learner and the ensemble accept them: from the run's own actors'
keys only, with no policy version newer than the learner's, and no more from one actor than
its share of the run's step budget."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from common.bus.bounds import actor_share
from common.config import RunConfig
from common.bus.wire import Message, WireError


def actor_names(cfg: RunConfig) -> set[str]:
    """The train actors' names, the last segment of their transitions and episodes keys."""
    return {f"actor-{i}" for i in range(cfg.cluster.actors)}


def check_versions(versions: Any, newest: int | None) -> None:
    """WireError when a row claims a policy version the learner has not published: only the
    learner's weights (its own key) carry versions, so no actor acted with it."""
    if newest is not None and int(np.max(versions)) > newest:
        raise WireError(f"policy_version {int(np.max(versions))} is ahead of the learner's {newest}")


class Intake:
    """Counts each actor's rows and cuts what goes beyond its share (counted in `over_share`)."""

    def __init__(self, cfg: RunConfig, received: dict[str, int] | None = None):
        self.share = actor_share(cfg)
        self.received: Counter[str] = Counter(received or {})
        self.over_share: Counter[str] = Counter()

    def take(self, msg: Message, newest: int | None = None) -> dict[str, np.ndarray] | None:
        """The rows of `msg` within its sender's share (None: none are); WireError when they
        claim a policy version newer than `newest` (the learner's updates, when known)."""
        arrays: dict[str, Any] = msg.arrays
        check_versions(arrays["policy_version"], newest)
        n, room = len(arrays["reward"]), self.share - self.received[msg.origin]
        if n > room:
            self.over_share[msg.origin] += n - max(room, 0)
            if room <= 0:
                return None
            arrays, n = {k: v[:room] for k, v in arrays.items()}, room
        self.received[msg.origin] += n
        return arrays
