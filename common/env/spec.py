"""What the environment fixes about a run, without importing the simulator: the action size,
the Kinematics features, the tensor widths they give, and the highway-env release the fast
simulator mirrors."""

from __future__ import annotations

import importlib.metadata
from dataclasses import dataclass

from common.config import ConfigError, EnvConfig, RunConfig

ACTION_DIM = 2  # ContinuousAction: acceleration, steering, each in [-1, 1]
KINEMATIC_FEATURES = ("presence", "x", "y", "vx", "vy")
FASTSIM_HIGHWAY_ENV = "1.12.1"  # the highway-env release common.env.fastsim mirrors bit for bit


@dataclass(frozen=True)
class Dims:
    """Widths of a run's tensors: the clean state s_t, the history h_t and the action a_t."""

    state: int
    history: int
    action: int = ACTION_DIM


def dims(cfg: RunConfig) -> Dims:
    """The tensor widths `cfg` implies (K observations of N vehicles x the features)."""
    state = cfg.env.observed_vehicles * len(KINEMATIC_FEATURES)
    return Dims(state=state, history=cfg.pomdp.history_length * state)


def highway_env_version() -> str:
    """The installed highway-env release."""
    return importlib.metadata.version("highway-env")


def check_installed(env: EnvConfig) -> None:
    """ConfigError unless accelerated mode is off or runs on the highway-env it mirrors."""
    installed = highway_env_version()
    if env.accelerated and installed != FASTSIM_HIGHWAY_ENV:
        raise ConfigError(
            f"env.accelerated: the accelerated simulator mirrors highway-env {FASTSIM_HIGHWAY_ENV}, "
            f"but {installed} is installed; --set env.accelerated=false runs stock highway-env")
