"""Accelerated subclasses of highway-env's HighwayEnv / HighwayEnvFast and their gym.make."""

from __future__ import annotations

import dataclasses
import logging
from typing import Any

import gymnasium as gym
import numpy as np
from highway_env import utils
from highway_env.envs.highway_env import HighwayEnv, HighwayEnvFast
from highway_env.vehicle.controller import ControlledVehicle

from common.env.fastsim import traffic
from common.env.fastsim.compiled import CompiledEnvMixin, core_status
from common.env.fastsim.geometry import UnsupportedScene
from common.env.fastsim.observation import FastKinematicObservation
from common.env.fastsim.road import FastRoad


class FastEnvMixin:
    """Swaps in `road_class` after the road is built, `observation_class` for observations and
    traffic.create_vehicles at reset; everything else (RNG use, rewards, termination) is
    upstream's."""

    road_class = FastRoad
    observation_class = FastKinematicObservation

    def _create_road(self) -> None:
        super()._create_road()
        self.road = self.road_class.from_road(self.road)

    def _create_vehicles(self) -> None:
        """Upstream's traffic at reset through traffic.create_vehicles (the same draws and
        vehicles, without upstream's scan of every vehicle per new vehicle), then
        HighwayEnvFast's rule that only controlled vehicles check collisions; upstream's own
        where the vehicle type creates its vehicles its own way."""
        if not traffic.create_vehicles(self):
            super()._create_vehicles()
            return
        if isinstance(self, HighwayEnvFast):
            for vehicle in self.road.vehicles:
                if vehicle not in self.controlled_vehicles:
                    vehicle.check_collisions = False

    def define_spaces(self) -> None:
        super().define_spaces()
        if self.config["observation"]["type"] != "Kinematics":
            raise UnsupportedScene("accelerated highway-env supports Kinematics observations only")
        self.observation_type = self.observation_class(self, **self.config["observation"])

    def _rewards(self, action: Any) -> dict[str, float]:
        """HighwayEnv._rewards, the same values, computed once per env step (step's reward and
        its info both ask): the lane count and AbstractLane.on_lane come from the straight
        road's geometry, np.clip on a scalar is comparisons."""
        key = (self.road, self.vehicle, self.steps, self.time)  # road, vehicle: by identity
        if getattr(self, "_rewards_key", None) == key:
            return dict(self._rewards_value)
        v, road = self.vehicle, self.road.geometry
        lane = v.target_lane_index[2] if isinstance(v, ControlledVehicle) else v.lane_index[2]
        forward_speed = v.speed * np.cos(v.heading)
        scaled_speed = utils.lmap(forward_speed, self.config["reward_speed_range"], [0, 1])
        k = v.lane_index[2]
        s, lateral = v.position[0] - road.start_x[k], v.position[1] - road.start_y[k]
        on_road = (abs(lateral) <= road.width[k] / 2 + 0
                   and -road.vehicle_length <= s < road.length[k] + road.vehicle_length)
        self._rewards_key = key
        self._rewards_value = {
            "collision_reward": float(v.crashed),
            "right_lane_reward": lane / max(road.count - 1, 1),
            "high_speed_reward": 0.0 if scaled_speed < 0 else 1.0 if scaled_speed > 1
            else scaled_speed,
            "on_road_reward": float(on_road),
        }
        return dict(self._rewards_value)


class FastHighwayEnv(FastEnvMixin, HighwayEnv):
    """highway-v0, accelerated (numpy)."""


class FastHighwayEnvFast(FastEnvMixin, HighwayEnvFast):
    """highway-fast-v0, accelerated (numpy)."""


class CompiledHighwayEnv(CompiledEnvMixin, FastEnvMixin, HighwayEnv):
    """highway-v0, accelerated (the compiled core)."""


class CompiledHighwayEnvFast(CompiledEnvMixin, FastEnvMixin, HighwayEnvFast):
    """highway-fast-v0, accelerated (the compiled core)."""


_warned: list[str] = []


def compiled_core_usable() -> bool:
    """Whether the compiled core can be used; says why not once per process."""
    core, why = core_status()
    if core is None and not _warned:
        _warned.append(why)
        logging.getLogger(__name__).warning("%s; the numpy simulator runs instead "
                                            "(bit-identical, slower; env.compiled=false "
                                            "silences this)", why)
    return core is not None


ACCELERATED = {HighwayEnv: FastHighwayEnv, HighwayEnvFast: FastHighwayEnvFast}
COMPILED = {HighwayEnv: CompiledHighwayEnv, HighwayEnvFast: CompiledHighwayEnvFast}


def make_env(env_id: str, config: dict[str, Any], compiled: bool = True,
             render_mode: str | None = None) -> gym.Env:
    """gym.make(env_id, config=config) with the accelerated class: the same wrappers and spec.
    `compiled`: the compiled core's class where it can be used (else one warning line, once
    per process, and the numpy path)."""
    spec = gym.spec(env_id)
    upstream = gym.envs.registration.load_env_creator(spec.entry_point)
    classes = COMPILED if compiled and compiled_core_usable() else ACCELERATED
    if upstream not in classes:
        raise ValueError(f"no accelerated version of {env_id} ({upstream.__name__})")
    return gym.make(dataclasses.replace(spec, entry_point=classes[upstream]), config=config,
                    render_mode=render_mode)
