"""The values the env can produce, from its highway-env config: what a receiver of transitions
may take for real (common.bus.bounds.ValueBounds is filled from these)."""

from __future__ import annotations

import importlib

import gymnasium as gym
import highway_env  # noqa: F401  (registers the highway-* ids)

from common.config import EnvConfig, PomdpConfig

NOISE_SIGMAS = 8.0  # observation noise beyond this many sigma is taken for a forgery (p < 1e-14)
RAW_BOUND = 1e4  # unnormalised kinematics (metres, m/s): a sanity bound, roads are shorter
REWARD_TERMS = ("collision_reward", "right_lane_reward", "high_speed_reward", "lane_change_reward")


def state_bound(env: EnvConfig) -> float:
    """|feature| of the clean Kinematics state: normalised features are clipped to [-1, 1]."""
    return 1.0 if env.normalize else RAW_BOUND


def observation_bound(env: EnvConfig, pomdp: PomdpConfig) -> float:
    """|feature| of a noisy observation (or history) row."""
    return state_bound(env) + NOISE_SIGMAS * pomdp.max_sigma


def reward_range(env: EnvConfig) -> tuple[float, float]:
    """highway-env's reward range for this scenario: [0, 1] when normalised, else the sum of
    the negative and of the positive reward terms."""
    module, _, name = gym.spec(env.env_id).entry_point.partition(":")
    config = {**getattr(importlib.import_module(module), name).default_config(), **env.highway_config}
    if config.get("normalize_reward", False):
        return 0.0, 1.0
    terms = [float(config.get(term, 0.0)) for term in REWARD_TERMS]
    return sum(min(t, 0.0) for t in terms), sum(max(t, 0.0) for t in terms)
