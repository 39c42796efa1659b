"""The integration half of Road.step: every vehicle's kinematic bicycle step, then the closest
lane of all vehicles at once (Vehicle.on_state_update without history recording)."""

from __future__ import annotations

import numpy as np
from highway_env.vehicle.kinematics import Vehicle

from common.env.fastsim.geometry import StraightRoad
from common.env.fastsim.snapshot import IDM


def step_vehicles(vehicles: list[Vehicle], kinds: list[int], road: StraightRoad, dt: float) -> None:
    """IDMVehicle.step / Vehicle.step for every vehicle, then their lane indices."""
    for vehicle, kind in zip(vehicles, kinds):
        if kind == IDM:
            vehicle.timer += dt
        integrate(vehicle, dt)
    position = np.array([v.position for v in vehicles])
    heading = np.array([v.heading for v in vehicles], dtype=float)
    for vehicle, lane in zip(vehicles, road.closest_lanes(position, heading).tolist()):
        vehicle.lane_index = road.indices[lane]
        vehicle.lane = road.lanes[lane]


def integrate(v: Vehicle, dt: float) -> None:
    """Vehicle.clip_actions, then Vehicle.step's state update (same expressions)."""
    action = v.action
    if v.crashed:
        action["steering"] = 0
        action["acceleration"] = -1.0 * v.speed
    steering = action["steering"] = float(action["steering"])
    acceleration = action["acceleration"] = float(action["acceleration"])
    speed = v.speed
    if speed > v.MAX_SPEED:
        acceleration = action["acceleration"] = min(acceleration, 1.0 * (v.MAX_SPEED - speed))
    elif speed < v.MIN_SPEED:
        acceleration = action["acceleration"] = max(acceleration, 1.0 * (v.MIN_SPEED - speed))
    beta = np.arctan(1 / 2 * np.tan(steering))
    course = v.heading + beta
    position = v.position
    x = position[0] + speed * float(np.cos(course)) * dt
    y = position[1] + speed * float(np.sin(course)) * dt
    if v.impact is not None:
        x += v.impact[0]
        y += v.impact[1]
        v.crashed = True
        v.impact = None
    position[0], position[1] = x, y
    v.heading += speed * np.sin(beta) / (v.LENGTH / 2) * dt
    v.speed += acceleration * dt
