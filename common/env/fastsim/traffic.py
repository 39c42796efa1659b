"""Traffic creation at reset: upstream's HighwayEnv._create_vehicles and Vehicle.create_random
(highway-env 1.12.1), the same random draws in the same order and the same vehicles.

Upstream places each new vehicle behind the frontmost vehicle of its lane: the largest
longitudinal coordinate of every vehicle on the road, recomputed over all of them for every
new vehicle (quadratic in the vehicle count: 1,275 `local_coordinates` calls for highway-v0's
51 vehicles). `Fronts` keeps that maximum per lane and folds in only the vehicles added since
it last looked, with upstream's own `local_coordinates`, so the value is the same. A
`Generator.choice` of one item from n is the generator's `integers(0, n)` (the same draw and
state), without choice's conversion of the items to an array.
"""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.road.lane import AbstractLane
from highway_env.road.road import Road
from highway_env.utils import near_split
from highway_env.vehicle.kinematics import Vehicle


class Fronts:
    """Per lane, the largest longitudinal coordinate of the road's vehicles (np.max's NaN rule:
    one NaN makes it NaN), while vehicles are only appended and none moves."""

    def __init__(self, road: Road):
        self.road = road
        self.counted: dict[AbstractLane, int] = {}
        self.front: dict[AbstractLane, float] = {}

    def of(self, lane: AbstractLane) -> np.float64:
        front = self.front.get(lane)
        for vehicle in self.road.vehicles[self.counted.get(lane, 0):]:
            x = lane.local_coordinates(vehicle.position)[0]
            if front is None or x != x or (front == front and x > front):
                front = x
        self.counted[lane] = len(self.road.vehicles)
        self.front[lane] = front
        return np.float64(front)


def choice(rng: np.random.Generator, items: list):
    """rng.choice(items): the same draw from the generator, without its array conversion."""
    return items[rng.integers(0, len(items))]


def create_random(cls: type[Vehicle], road: Road, fronts: Fronts, speed: float | None = None,
                  lane_id: int | None = None, spacing: float = 1) -> Vehicle:
    """Vehicle.create_random(road, speed, lane_id=lane_id, spacing=spacing) for `cls`."""
    _from = choice(road.np_random, list(road.network.graph.keys()))
    _to = choice(road.np_random, list(road.network.graph[_from].keys()))
    _id = lane_id if lane_id is not None else int(
        road.np_random.integers(0, len(road.network.graph[_from][_to])))
    lane = road.network.get_lane((_from, _to, _id))
    if speed is None:
        if lane.speed_limit is not None:
            speed = road.np_random.uniform(0.7 * lane.speed_limit, 0.8 * lane.speed_limit)
        else:
            speed = road.np_random.uniform(Vehicle.DEFAULT_INITIAL_SPEEDS[0],
                                           Vehicle.DEFAULT_INITIAL_SPEEDS[1])
    default_spacing = 12 + 1.0 * speed
    offset = spacing * default_spacing * np.exp(-5 / 40 * len(road.network.graph[_from][_to]))
    x0 = fronts.of(lane) if len(road.vehicles) else 3 * offset
    x0 += offset * road.np_random.uniform(0.9, 1.1)
    return cls(road, lane.position(x0, 0), lane.heading_at(x0), speed)


def upstream_create_random(cls: type) -> bool:
    """Whether `cls` creates its random vehicles with Vehicle.create_random (not its own)."""
    return getattr(cls.create_random, "__func__", None) is Vehicle.create_random.__func__


def create_vehicles(env) -> bool:
    """HighwayEnv._create_vehicles on `env`; False (nothing done) where the configured vehicle
    type has a create_random of its own."""
    other_vehicles_type = utils.class_from_path(env.config["other_vehicles_type"])
    if not upstream_create_random(other_vehicles_type):
        return False
    road, fronts = env.road, Fronts(env.road)
    other_per_controlled = near_split(env.config["vehicles_count"],
                                      num_bins=env.config["controlled_vehicles"])
    env.controlled_vehicles = []
    for others in other_per_controlled:
        vehicle = create_random(Vehicle, road, fronts, speed=25.0,
                                lane_id=env.config["initial_lane_id"],
                                spacing=env.config["ego_spacing"])
        vehicle = env.action_type.vehicle_class(road, vehicle.position, vehicle.heading,
                                                vehicle.speed)
        env.controlled_vehicles.append(vehicle)
        road.vehicles.append(vehicle)
        for _ in range(others):
            vehicle = create_random(other_vehicles_type, road, fronts,
                                    spacing=1 / env.config["vehicles_density"])
            vehicle.randomize_behavior()
            road.vehicles.append(vehicle)
    return True
