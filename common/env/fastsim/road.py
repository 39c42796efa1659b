"""FastRoad: a highway_env Road whose act, step and neighbour search run on a Snapshot."""

from __future__ import annotations

from highway_env.road.road import LaneIndex, Road
from highway_env.vehicle.kinematics import Vehicle

from common.env.fastsim import behavior, collisions, dynamics
from common.env.fastsim.geometry import StraightRoad, UnsupportedScene
from common.env.fastsim.snapshot import Snapshot


class FastRoad(Road):
    """Road with the same behaviour, accelerated; vehicles must move only through `step`.

    The snapshot (lane coordinates and neighbour tables of every vehicle) is built at most once
    per simulation step: `step` invalidates it, and it is rebuilt on first use after that, or
    when the vehicle list is replaced or grows.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.geometry = StraightRoad.of(self.network)
        self._version = 0
        self._snapshot: Snapshot | None = None

    @classmethod
    def from_road(cls, road: Road) -> "FastRoad":
        """A FastRoad with `road`'s network, vehicles, objects and random generator."""
        return cls(network=road.network, vehicles=road.vehicles, road_objects=road.objects,
                   np_random=road.np_random, record_history=road.record_history,
                   neighbour_vehicles_connected_lanes=road.neighbour_vehicles_connected_lanes)

    def snapshot(self) -> Snapshot:
        """The current Snapshot, rebuilt if vehicles moved, or were added or replaced."""
        snap = self._snapshot
        if (snap is None or snap.version != self._version or snap.vehicles is not self.vehicles
                or snap.count != len(self.vehicles)):
            if self.objects or self.record_history:
                raise UnsupportedScene("accelerated highway-env supports no road objects and no "
                                       "trajectory recording")
            snap = self._snapshot = Snapshot(self.vehicles, self.geometry, self._version)
        return snap

    def act(self) -> None:
        """Road.act."""
        behavior.act(self.snapshot())

    def step(self, dt: float) -> None:
        """Road.step: integrate every vehicle, then resolve collisions."""
        kinds = self.snapshot().kind
        self._version += 1
        dynamics.step_vehicles(self.vehicles, kinds, self.geometry, dt)
        collisions.handle_collisions(self.snapshot(), dt)

    def neighbour_vehicles(self, vehicle: Vehicle, lane_index: LaneIndex = None
                           ) -> tuple[Vehicle | None, Vehicle | None]:
        """Road.neighbour_vehicles, from the snapshot's tables."""
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        snap = self.snapshot()
        i = snap.vehicles.index(vehicle)
        front, rear = snap.front[lane_index[2]][i], snap.rear[lane_index[2]][i]
        return (snap.vehicles[front] if front >= 0 else None,
                snap.vehicles[rear] if rear >= 0 else None)
