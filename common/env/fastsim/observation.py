"""KinematicObservation without pandas: Road.close_objects_to and Vehicle.to_dict from a
Snapshot, then upstream's own normalize_obs on a dict of numpy columns."""

from __future__ import annotations

from typing import Any

import numpy as np
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.common.observation import KinematicObservation

from common.env.fastsim.geometry import UnsupportedScene
from common.env.fastsim.snapshot import Snapshot

FEATURES = ("presence", "x", "y", "vx", "vy")
DISTANCE_TOLERANCE = 1e-6  # [m] closer calls than this take np.linalg.norm, as upstream


class FastKinematicObservation(KinematicObservation):
    """KinematicObservation (order "sorted") of presence/x/y/vx/vy on an accelerated road."""

    def __init__(self, env: AbstractEnv, **kwargs: Any) -> None:
        super().__init__(env, **kwargs)
        if self.order != "sorted" or not set(self.features) <= set(FEATURES):
            raise UnsupportedScene(f"accelerated Kinematics observation supports order 'sorted' "
                                   f"and features {FEATURES}, got {self.order!r}, {self.features}")

    def observe(self) -> np.ndarray:
        """KinematicObservation.observe, the same float32 array."""
        if not self.env.road:
            return np.zeros(self.space().shape)
        snap = self.env.road.snapshot()
        ego = self.observer_vehicle
        e = snap.vehicles.index(ego)
        rows = [e] + self.close_vehicles(snap, e)
        velocity = np.array([snap.velocity(k) for k in rows])
        columns = {"presence": np.ones(len(rows)), "x": snap.position[rows, 0],
                   "y": snap.position[rows, 1], "vx": velocity[:, 0], "vy": velocity[:, 1]}
        if not self.absolute:  # Vehicle.to_dict(origin_vehicle): d[key] -= origin_dict[key]
            for key in ("x", "y", "vx", "vy"):
                columns[key][1:] -= columns[key][0]
        columns = {feature: columns[feature] for feature in self.features}
        if self.normalize:
            columns = self.normalize_obs(columns)
        obs = np.zeros((self.vehicles_count, len(self.features)))
        obs[:len(rows)] = np.stack([columns[f] for f in self.features], axis=1)
        return obs.astype(self.space().dtype)

    def close_vehicles(self, snap: Snapshot, e: int) -> list[int]:
        """Road.close_objects_to(ego, PERCEPTION_DISTANCE, count=vehicles_count - 1, sorted)."""
        ego = snap.vehicles[e]
        delta = snap.position - snap.position[e]
        distance = np.sqrt(delta[:, 0] ** 2 + delta[:, 1] ** 2)
        limit = self.env.PERCEPTION_DISTANCE
        close = distance < limit
        for k in np.flatnonzero(np.abs(distance - limit) <= DISTANCE_TOLERANCE).tolist():
            close[k] = np.linalg.norm(snap.vehicles[k].position - ego.position) < limit
        close[e] = False
        lane_s = snap.s_array[snap.lane[e]]
        ahead = lane_s - lane_s[e]  # ego.lane_distance_to(v)
        if not self.see_behind:
            close &= -2 * ego.LENGTH < ahead
        found = np.flatnonzero(close)
        found = found[np.argsort(np.abs(ahead[found]), kind="stable")]
        count = self.vehicles_count - 1
        if count:
            found = found[:count]
        return found[-self.vehicles_count + 1:].tolist()
