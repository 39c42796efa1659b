"""An accelerated, bit-identical re-implementation of highway-env 1.12.1's hot paths.

`make_env(env_id, config)` builds highway-v0 / highway-fast-v0 whose trajectories (observations,
rewards, terminations, crashes) equal stock highway-env's exactly for the same seed and actions.
Nothing upstream is patched: the accelerated env is a subclass that swaps in a Road subclass and
an observation subclass per instance, so stock and accelerated envs coexist in one process.

What it mirrors (highway_env.<module>.<Class>.<method>), and where:

- geometry: road.road.RoadNetwork.get_closest_lane_index,
  road.lane.AbstractLane.distance_with_heading, AbstractLane.local_angle, utils.wrap_to_pi,
  road.lane.StraightLane.local_coordinates
- snapshot: road.road.Road.neighbour_vehicles, road.lane.AbstractLane.on_lane,
  vehicle.objects.RoadObject.direction, vehicle.kinematics.Vehicle.velocity
- behavior: road.road.Road.act, vehicle.behavior.IDMVehicle.act, IDMVehicle.acceleration,
  IDMVehicle.desired_gap, IDMVehicle.change_lane_policy, IDMVehicle.mobil,
  vehicle.controller.ControlledVehicle.steering_control, ControlledVehicle.follow_road (its
  AbstractLane.after_end test; the lane switch itself is upstream's),
  AbstractLane.is_reachable_from, vehicle.objects.RoadObject.lane_distance_to
- dynamics: road.road.Road.step (integration), IDMVehicle.step, vehicle.kinematics.Vehicle.step,
  Vehicle.clip_actions, Vehicle.on_state_update
- collisions: road.road.Road.step (collision loop), vehicle.objects.RoadObject.handle_collisions
  and RoadObject._is_colliding (broad phase only; contacts run upstream's own code),
  utils.are_polygons_intersecting (as a conservative filter)
- observation: envs.common.observation.KinematicObservation.observe,
  road.road.Road.close_objects_to, vehicle.kinematics.Vehicle.to_dict
- road: road.road.Road (act, step, neighbour_vehicles)
- env: envs.highway_env.HighwayEnv / HighwayEnvFast (_create_road, define_spaces)

Exactness rests on: lanes straight along +x (local coordinates are exact differences), upstream's
expressions kept term by term, the same numpy calls for transcendentals and 2-vector dot products
(whose BLAS rounding is not reproduced by hand), upstream's scan orders and tie rules, and
margins on every vectorised distance test, with borderline cases sent to upstream's exact code.
Anything else (other vehicle classes, routes, road objects, curved lanes) raises UnsupportedScene.
"""

from common.env.fastsim.env import make_env
from common.env.fastsim.geometry import UnsupportedScene

__all__ = ["make_env", "UnsupportedScene"]
