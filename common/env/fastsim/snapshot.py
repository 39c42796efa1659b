"""One simulation instant as arrays: every vehicle's lane coordinates on every lane, on-lane
masks, and both neighbours of every vehicle on every lane, computed once after positions change.

Only positions, headings, speeds and lanes are read, and those change only in `Road.step`: the
snapshot stays valid through the next frame's `act` phase and observation.
"""

from __future__ import annotations

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from common.env.fastsim.geometry import StraightRoad, UnsupportedScene

KINEMATIC, IDM = 0, 1  # vehicle kinds: a plain kinematic Vehicle (the ego), IDM traffic


def vehicle_kind(vehicle: Vehicle) -> int:
    """KINEMATIC or IDM; UnsupportedScene for any other class or a routed IDM vehicle."""
    if type(vehicle) is IDMVehicle and not vehicle.route:
        return IDM
    if type(vehicle) is Vehicle:
        return KINEMATIC
    raise UnsupportedScene(f"accelerated highway-env supports route-less IDMVehicle traffic and a "
                           f"kinematic Vehicle ego, not {type(vehicle).__name__}")


class Snapshot:
    """Positions, lane coordinates and neighbour tables of `vehicles` at one instant.

    `s[k][i]`, `lat[k][i]`: vehicle i's (longitudinal, lateral) coordinates on lane k, exactly
    StraightLane.local_coordinates. `front[k][i]`, `rear[k][i]`: the index of the vehicle
    Road.neighbour_vehicles returns for vehicle i on lane k, or -1 for None.
    """

    def __init__(self, vehicles: list[Vehicle], road: StraightRoad, version: int):
        self.vehicles, self.road, self.version = vehicles, road, version
        self.count = n = len(vehicles)
        self.kind = [vehicle_kind(v) for v in vehicles]
        self.position = np.array([v.position for v in vehicles], dtype=float).reshape(n, 2)
        self.speed = [v.speed for v in vehicles]
        self.heading = [v.heading for v in vehicles]
        self.lane = [v.lane_index[2] for v in vehicles]
        s = self.position[:, 0][None, :] - road.start_x[:, None]
        lat = self.position[:, 1][None, :] - road.start_y[:, None]
        self.s_array = s
        self.s, self.lat = s.tolist(), lat.tolist()
        # AbstractLane.on_lane(margin=1), as used by Road.neighbour_vehicles
        on_lane = ((np.abs(lat) <= road.width[:, None] / 2 + 1)
                   & (-road.vehicle_length <= s) & (s < road.length[:, None] + road.vehicle_length))
        self.front, self.rear = self._neighbours(s, on_lane)
        self._direction: list[np.ndarray | None] = [None] * n
        self._velocity: list[np.ndarray | None] = [None] * n

    @staticmethod
    def _neighbours(s: np.ndarray, on_lane: np.ndarray) -> tuple[list, list]:
        """Road.neighbour_vehicles for every (lane, vehicle): [lane][i] -> index or -1.

        Upstream scans vehicles in order: the front one is the last with the smallest s >= s_i
        (it replaces on `s_v <= s_front`), the rear one the first with the largest s < s_i.
        """
        n = s.shape[1]
        candidate = on_lane[:, None, :] & ~np.eye(n, dtype=bool)[None]  # [lane, i, j]
        ahead = s[:, None, :] >= s[:, :, None]  # s_j >= s_i
        front_key = np.where(candidate & ahead, s[:, None, :], np.inf)
        front = n - 1 - np.argmin(front_key[:, :, ::-1], axis=2)
        front[np.isinf(front_key.min(axis=2, initial=np.inf))] = -1
        rear_key = np.where(candidate & ~ahead, s[:, None, :], -np.inf)
        rear = np.argmax(rear_key, axis=2)
        rear[np.isinf(rear_key.max(axis=2, initial=-np.inf))] = -1
        return front.tolist(), rear.tolist()

    def direction(self, i: int) -> np.ndarray:
        """RoadObject.direction of vehicle i: [cos(heading), sin(heading)]."""
        d = self._direction[i]
        if d is None:
            h = self.heading[i]
            d = self._direction[i] = np.array([np.cos(h), np.sin(h)])
        return d

    def velocity(self, i: int) -> np.ndarray:
        """Vehicle.velocity of vehicle i: speed * direction."""
        v = self._velocity[i]
        if v is None:
            v = self._velocity[i] = self.speed[i] * self.direction(i)
        return v
