"""The occluded, noisy highway as a Gymnasium env, for any library that trains on one:
`gymnasium.make("bagsac/HighwayPOMDP-v0", level="severe", history=3)` once this module is
imported (`import common.env.gym_env`), or in one line with
`gymnasium.make("common.env.gym_env:bagsac/HighwayPOMDP-v0", ...)`.

The observation is the history h_t (the last `history` corrupted observations o_t, flattened,
oldest first); `info` carries the privileged clean state s_t ("state"), whether o_t fell in a
blind spell ("blind", blackout occlusion), and highway-env's "crashed" and "speed". Actions are
highway-env's continuous [acceleration, steering] in [-1, 1]. The compiled simulator runs
underneath where it can (bit-identical to highway-env).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from common.config import STRAIGHT_ENV_IDS, EnvConfig, PomdpConfig, RunConfig, set_field
from common.env.pomdp import PomdpEnv
from common.env.spec import ACTION_DIM, KINEMATIC_FEATURES

ENV_ID = "bagsac/HighwayPOMDP-v0"


class HighwayPOMDPEnv(gym.Env):
    """The paper's POMDP (Eq. 1) over highway-env. `level`: mild, moderate, severe or blackout;
    `history`: K; `env_id`: the highway-env scenario; `occlusion_mode`: iid, markov, blackout or sight (line of sight);
    any other PomdpConfig or EnvConfig field by name (for example noise_std=0.2)."""

    metadata = {"render_modes": []}

    def __init__(self, level: str = "severe", history: int = 3, env_id: str = "highway-v0",
                 occlusion_mode: str | None = None, **fields: Any):
        self.env_cfg = EnvConfig(env_id=env_id, accelerated=env_id in STRAIGHT_ENV_IDS)
        self.pomdp = PomdpConfig(level=level, history_length=history)
        if level == "blackout":
            self.pomdp.occlusion_mode = "blackout"
        if occlusion_mode is not None:
            self.pomdp.occlusion_mode = occlusion_mode
        for name, value in fields.items():
            section = self.pomdp if hasattr(self.pomdp, name) else self.env_cfg
            if not hasattr(section, name):
                raise TypeError(f"HighwayPOMDPEnv: no field {name!r} in PomdpConfig or EnvConfig")
            set_field(section, name, value)
        RunConfig(env=self.env_cfg, pomdp=self.pomdp).validate()  # ConfigError names the field
        state_dim = self.env_cfg.observed_vehicles * len(KINEMATIC_FEATURES)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (history * state_dim,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        self._env: PomdpEnv | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if self._env is None:  # seeded from Gymnasium's generator when no seed is given
            first = seed if seed is not None else int(self.np_random.integers(2**31))
            self._env = PomdpEnv(self.env_cfg, self.pomdp, first)
        elif seed is None:
            seed = int(self.np_random.integers(2**31))
        state, history = self._env.reset(seed=seed)
        return history, {"state": state, "blind": self._env.obs_model.blind}

    def step(self, action):
        out = self._env.step(np.asarray(action, dtype=np.float32))
        info = {"state": out.state, "blind": out.blind, "crashed": out.crashed,
                "speed": out.speed}
        return out.history, out.reward, out.terminated, out.truncated, info

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=HighwayPOMDPEnv)
