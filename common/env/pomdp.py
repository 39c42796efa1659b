"""The driving POMDP: highway-env's clean Kinematics state s_t, the corrupted observation
o_t = M_t * s_t + eps_t (paper Eq. 1) and the observation history h_t.

Rows of the 5x5 Kinematics matrix are vehicles (row 0 is the ego, never occluded); columns
are presence, x, y, vx, vy. An occluded row is all zero, presence included; visible, present
rows get Gaussian noise on x, y, vx, vy (presence stays 1, empty rows stay 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gymnasium as gym
import highway_env  # noqa: F401  (registers the highway-* ids)
import numpy as np

from common.config import EnvConfig, PomdpConfig
from common.env import fastsim
from common.env.sight import hidden_by_nearer
from common.env.spec import KINEMATIC_FEATURES, check_installed
from common.env.spells import SpellSchedule


def highway_config(env_cfg: EnvConfig) -> dict:
    """The config handed to highway-env: Kinematics observations, continuous actions."""
    return {
        "observation": {
            "type": "Kinematics",
            "vehicles_count": env_cfg.observed_vehicles,
            "features": list(KINEMATIC_FEATURES),
            "normalize": env_cfg.normalize,
            "absolute": False,
            "order": "sorted",
        },
        "action": {"type": "ContinuousAction"},
        "policy_frequency": env_cfg.policy_frequency,
        **env_cfg.highway_config,
    }


def make_highway(env_cfg: EnvConfig, render_mode: str | None = None) -> gym.Env:
    """A highway-env instance with Kinematics observations and continuous actions; accelerated
    (common.env.fastsim, bit-identical; its compiled core unless `env_cfg.compiled` is false)
    unless `env_cfg.accelerated` is false. `render_mode`: highway-env's (rgb_array for video)."""
    config = highway_config(env_cfg)
    if env_cfg.accelerated:
        check_installed(env_cfg)
        return fastsim.make_env(env_cfg.env_id, config, compiled=env_cfg.compiled,
                                render_mode=render_mode)
    return gym.make(env_cfg.env_id, config=config, render_mode=render_mode)


class Occluder:
    """Per-row visibility masks: i.i.d. Bernoulli (modes iid and blackout), or a two-state
    Markov chain per row.

    The chain leaves the occluded state with probability 1/L (mean burst length L) and enters
    it with probability p / (L (1 - p)), so its stationary occlusion rate is p.
    """

    def __init__(self, num_rows: int, p: float, mode: str, mean_burst: float,
                 rng: np.random.Generator):
        self.num_rows, self.p, self.mode, self.rng = num_rows, p, mode, rng
        self.p_leave = 1.0 / mean_burst
        self.p_enter = p / (mean_burst * (1.0 - p)) if p > 0 else 0.0
        self.occluded = np.zeros(num_rows, dtype=bool)

    def reset(self) -> None:
        """Start an episode; the Markov chain starts from its stationary distribution."""
        self.occluded = self.rng.random(self.num_rows) < self.p
        self.occluded[0] = False

    def sample(self, p: float | None = None) -> np.ndarray:
        """Occlusion flags for this step (row 0, the ego, is always visible); `p`: this step's
        i.i.d. occlusion probability instead of the configured one."""
        draw = self.rng.random(self.num_rows)
        if self.mode != "markov":
            self.occluded = draw < (self.p if p is None else p)
        else:
            self.occluded = np.where(self.occluded, draw >= self.p_leave, draw < self.p_enter)
        self.occluded[0] = False
        return self.occluded


def in_metres(observation_type, rows: np.ndarray) -> np.ndarray:
    """Kinematics rows (presence, x, y, vx, vy) with x, y back in metres (undoing highway-env's
    normalisation when it is on); x, y of rows 1.. stay relative to the ego."""
    out = np.asarray(rows, dtype=np.float64).copy()
    if observation_type.normalize:
        for col, feature in ((1, "x"), (2, "y")):
            lo, hi = observation_type.features_range[feature]
            out[:, col] = lo + (out[:, col] + 1.0) * (hi - lo) / 2.0
    return out


class ObservationModel:
    """Turns a clean Kinematics matrix s_t into the sensor observation o_t. In occlusion mode
    sight, `metres` maps the matrix's x, y to metres for the line-of-sight test."""

    def __init__(self, pomdp: PomdpConfig, num_rows: int, rng: np.random.Generator,
                 metres: Callable[[np.ndarray], np.ndarray] | None = None):
        self.sigma = pomdp.sigma
        self.blind_sigma, self.blind_p = pomdp.blind_noise_std, pomdp.blind_occlusion_prob
        self.occluder = Occluder(num_rows, pomdp.p_occlude, pomdp.occlusion_mode,
                                 pomdp.mean_burst_length, rng)
        self.spells = SpellSchedule(pomdp, rng) if pomdp.occlusion_mode == "blackout" else None
        self.blind = False  # whether the latest observation fell in a blind spell
        self.metres = metres if pomdp.occlusion_mode == "sight" else None
        self.occluded = np.zeros(num_rows, dtype=bool)  # the latest observation's hidden rows
        self.reseed(rng)

    def reseed(self, rng: np.random.Generator) -> None:
        """Draw occlusion, noise and spells from `rng` from now on."""
        self.rng = self.occluder.rng = rng
        if self.spells is not None:
            self.spells.rng = rng

    def reset(self) -> None:
        if self.spells is not None:
            self.spells.reset()
        self.occluder.reset()

    def observe(self, state: np.ndarray) -> np.ndarray:
        """o_t for a (rows, features) state; returns a new float32 array of the same shape."""
        obs = state.astype(np.float32, copy=True)
        sigma, p = self.sigma, None
        if self.spells is not None:
            self.blind = self.spells.advance()
            if self.blind:
                sigma, p = self.blind_sigma, self.blind_p
        if self.metres is not None:
            occluded = hidden_by_nearer(self.metres(state))
        else:
            occluded = self.occluder.sample(p)
        self.occluded = occluded
        obs[occluded] = 0.0
        if sigma > 0:
            noisy = (obs[:, 0] > 0.5).nonzero()[0]  # occluded rows are all zero by now
            if noisy.size:
                noise = self.rng.normal(0.0, sigma, size=(noisy.size, obs.shape[1] - 1))
                obs[noisy, 1:] += noise.astype(np.float32)
        return obs


class History:
    """The last K flattened observations, oldest first, zero-padded at episode start."""

    def __init__(self, length: int, obs_dim: int):
        self.obs_dim = obs_dim
        self.buffer = np.zeros(length * obs_dim, dtype=np.float32)

    def reset(self) -> None:
        self.buffer[:] = 0.0

    def push(self, obs: np.ndarray) -> np.ndarray:
        """Append o_t and return a copy of h_t."""
        self.buffer[:-self.obs_dim] = self.buffer[self.obs_dim:]
        self.buffer[-self.obs_dim:] = obs.reshape(-1)
        return self.buffer.copy()


@dataclass
class Step:
    """One env step as both actors and the critic see it."""

    state: np.ndarray  # s_{t+1}, flattened clean state (privileged)
    history: np.ndarray  # h_{t+1}, last K observations
    reward: float
    terminated: bool  # a true terminal (crash): no bootstrap
    truncated: bool  # time limit: bootstrap
    crashed: bool
    speed: float
    blind: bool = False  # o_{t+1} fell in a blind spell (occlusion mode blackout)


class PomdpEnv:
    """highway-env wrapped as the paper's POMDP; seeded for reproducibility."""

    def __init__(self, env_cfg: EnvConfig, pomdp: PomdpConfig, seed: int,
                 render_mode: str | None = None):
        self.env = make_highway(env_cfg, render_mode)
        self.seed = seed
        self._needs_seed = True
        rows = env_cfg.observed_vehicles
        self.obs_model = ObservationModel(pomdp, rows, np.random.default_rng([seed, 1]),
                                          lambda s: in_metres(self.env.unwrapped.observation_type, s))
        self.history = History(pomdp.history_length, env_cfg.observed_vehicles * len(KINEMATIC_FEATURES))
        self.env.action_space.seed(seed)

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Start an episode; returns (s_0, h_0). The first reset uses the constructor's seed."""
        if seed is not None:
            self.obs_model.reseed(np.random.default_rng([seed, 1]))
        elif self._needs_seed:
            seed = self.seed
        self._needs_seed = False
        state, _ = self.env.reset(seed=seed)
        self.obs_model.reset()
        self.history.reset()
        return self._split(state)

    def step(self, action: np.ndarray) -> Step:
        state, reward, terminated, truncated, info = self.env.step(action)
        s, h = self._split(state)
        return Step(s, h, float(reward), bool(terminated), bool(truncated),
                    bool(info.get("crashed", False)), float(info.get("speed", 0.0)),
                    self.obs_model.blind)

    def rng_state(self) -> dict:
        """The generators of traffic (highway-env's) and of occlusion and noise."""
        return {"env": self.env.unwrapped.np_random.bit_generator.state,
                "obs": self.obs_model.rng.bit_generator.state}

    def set_rng_state(self, state: dict) -> None:
        self.env.unwrapped.np_random.bit_generator.state = state["env"]
        self.obs_model.rng.bit_generator.state = state["obs"]

    def _split(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs = self.obs_model.observe(state)
        return state.reshape(-1).astype(np.float32), self.history.push(obs)

    def close(self) -> None:
        self.env.close()
