"""The road geometry the accelerated simulator supports: one road of straight lanes along +x.

On such a lane `StraightLane.local_coordinates` is exactly (x - start_x, y - start_y): its
direction is (1, 0), so upstream's np.dot adds an exact zero product. Every lane quantity the
simulator needs is kept here as one array (or list) entry per lane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import StraightLane
from highway_env.road.road import LaneIndex, RoadNetwork


class UnsupportedScene(ValueError):
    """The scene uses something the accelerated simulator does not mirror."""

    def __init__(self, what: str) -> None:
        super().__init__(f"{what}; --set env.accelerated=false runs stock highway-env")


@dataclass(frozen=True)
class StraightRoad:
    """Per-lane arrays of a single straight road; lane k is `indices[k]` in the network."""

    lanes: list[StraightLane]
    indices: list[LaneIndex]
    start_x: np.ndarray
    start_y: np.ndarray
    length: np.ndarray
    width: np.ndarray
    heading: np.ndarray
    speed_limit: list[float | None]
    forbidden: list[bool]
    vehicle_length: float  # AbstractLane.VEHICLE_LENGTH

    @classmethod
    def of(cls, network: RoadNetwork) -> "StraightRoad":
        """The geometry of `network`, or UnsupportedScene if it is not one straight +x road."""
        roads = [(a, b, lanes) for a, tos in network.graph.items() for b, lanes in tos.items()]
        if len(roads) != 1:
            raise UnsupportedScene(f"accelerated highway-env needs a single road, got {len(roads)}")
        _from, _to, lanes = roads[0]
        if _from == _to:  # then no road would follow it (follow_road keeps the target lane)
            raise UnsupportedScene("accelerated highway-env needs a road between two nodes")
        for lane in lanes:
            if type(lane) is not StraightLane or lane.direction.tolist() != [1.0, 0.0] \
                    or lane.direction_lateral.tolist() != [0.0, 1.0] or lane.heading != 0.0:
                raise UnsupportedScene("accelerated highway-env needs straight lanes along +x")
        return cls(
            lanes=list(lanes),
            indices=[(_from, _to, k) for k in range(len(lanes))],
            start_x=np.array([lane.start[0] for lane in lanes]),
            start_y=np.array([lane.start[1] for lane in lanes]),
            length=np.array([lane.length for lane in lanes]),
            width=np.array([lane.width_at(0) for lane in lanes]),
            heading=np.array([lane.heading for lane in lanes]),
            speed_limit=[lane.speed_limit for lane in lanes],
            forbidden=[bool(lane.forbidden) for lane in lanes],
            vehicle_length=float(lanes[0].VEHICLE_LENGTH),
        )

    @property
    def count(self) -> int:
        return len(self.lanes)

    def closest_lanes(self, position: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """RoadNetwork.get_closest_lane_index for n vehicles at once: lane numbers, shape (n,).

        The same L1 distance with heading as AbstractLane.distance_with_heading, term by term in
        upstream's order, and argmin's first-minimum tie rule.
        """
        s = position[:, 0][None, :] - self.start_x[:, None]
        r = position[:, 1][None, :] - self.start_y[:, None]
        angle = np.abs(((heading[None, :] - self.heading[:, None] + np.pi) % (2 * np.pi)) - np.pi)
        distance = (np.abs(r) + np.maximum(s - self.length[:, None], 0) + np.maximum(0 - s, 0)
                    + 1.0 * angle)
        return np.argmin(distance, axis=0)
