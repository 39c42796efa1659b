"""Accelerated subclasses of highway-env's HighwayEnv / HighwayEnvFast and their gym.make."""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
from highway_env.envs.highway_env import HighwayEnv, HighwayEnvFast

from common.env.fastsim.geometry import UnsupportedScene
from common.env.fastsim.observation import FastKinematicObservation
from common.env.fastsim.road import FastRoad


class FastEnvMixin:
    """Swaps in FastRoad after the road is built and FastKinematicObservation for observations;
    everything else (scenario creation, RNG use, rewards, termination) is upstream's."""

    def _create_road(self) -> None:
        super()._create_road()
        self.road = FastRoad.from_road(self.road)

    def define_spaces(self) -> None:
        super().define_spaces()
        if self.config["observation"]["type"] != "Kinematics":
            raise UnsupportedScene("accelerated highway-env supports Kinematics observations only")
        self.observation_type = FastKinematicObservation(self, **self.config["observation"])


class FastHighwayEnv(FastEnvMixin, HighwayEnv):
    """highway-v0, accelerated."""


class FastHighwayEnvFast(FastEnvMixin, HighwayEnvFast):
    """highway-fast-v0, accelerated."""


ACCELERATED = {HighwayEnv: FastHighwayEnv, HighwayEnvFast: FastHighwayEnvFast}


def make_env(env_id: str, config: dict[str, Any]) -> gym.Env:
    """gym.make(env_id, config=config) with the accelerated class: the same wrappers and spec."""
    spec = gym.spec(env_id)
    upstream = gym.envs.registration.load_env_creator(spec.entry_point)
    if upstream not in ACCELERATED:
        raise ValueError(f"no accelerated version of {env_id} ({upstream.__name__})")
    return gym.make(dataclasses.replace(spec, entry_point=ACCELERATED[upstream]), config=config)
