"""Blind spells: the `blackout` occlusion mode's abrupt uncertainty shifts.

Each episode alternates clear spells (the run's POMDP level: its noise and i.i.d. occlusion)
and blind spells (`pomdp.blind_occlusion_prob` and `pomdp.blind_noise_std`). An episode starts
clear; every spell's length in env steps is geometric with mean `pomdp.mean_clear_steps` or
`pomdp.mean_blind_steps`, drawn from the observation model's generator when the spell starts,
so onsets and lengths are random and seeded like the occlusion itself.
"""

from __future__ import annotations

import numpy as np

from common.config import PomdpConfig


class SpellSchedule:
    """Which spell each observation of an episode falls in."""

    def __init__(self, pomdp: PomdpConfig, rng: np.random.Generator):
        self.mean_clear, self.mean_blind = pomdp.mean_clear_steps, pomdp.mean_blind_steps
        self.rng = rng
        self.blind, self.left = False, 0

    def reset(self) -> None:
        """Start an episode in a clear spell of random length."""
        self.blind = False
        self.left = self._length()

    def advance(self) -> bool:
        """The spell of the next observation (the reset's observation is the first)."""
        if self.left == 0:
            self.blind = not self.blind
            self.left = self._length()
        self.left -= 1
        return self.blind

    def _length(self) -> int:
        return int(self.rng.geometric(1.0 / (self.mean_blind if self.blind else self.mean_clear)))
