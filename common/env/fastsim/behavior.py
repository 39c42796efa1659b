"""The act phase of one frame: IDMVehicle's IDM acceleration, MOBIL lane changes and
ControlledVehicle's lane-following steering, evaluated against a Snapshot.

Vehicles act in road order, as in Road.act; a vehicle's new target lane is visible to the
vehicles after it. The arithmetic is upstream's, expression by expression: transcendental
functions and 2-vector dot products are the same numpy calls on the same values, np.clip on
scalars is replaced by comparisons (the same value), and lane coordinates come from the
snapshot (exactly StraightLane.local_coordinates).
"""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.vehicle.behavior import IDMVehicle

from common.env.fastsim.snapshot import IDM, Snapshot

QUARTER_PI = np.pi / 4


def clip(x: float, low: float, high: float) -> float:
    """np.clip's value for a scalar."""
    return low if x < low else high if x > high else x


def act(snap: Snapshot) -> None:
    """Road.act: every vehicle decides its action for the next frame."""
    targets = np.array([v.target_lane_index[2] if kind == IDM else -1
                        for v, kind in zip(snap.vehicles, snap.kind)])
    lanes = np.array(snap.lane)
    for i, vehicle in enumerate(snap.vehicles):
        if snap.kind[i] == IDM:
            idm_act(snap, i, vehicle, targets, lanes)
        else:
            vehicle.act()


def idm_act(snap: Snapshot, i: int, me: IDMVehicle, targets: np.ndarray, lanes: np.ndarray) -> None:
    """IDMVehicle.act for vehicle i; `targets` tracks every controlled vehicle's target lane."""
    if me.crashed:
        return
    road = snap.road
    target = me.target_lane_index[2]
    if snap.s[target][i] > road.length[target] - road.vehicle_length / 2:  # AbstractLane.after_end
        me.follow_road()
        target = targets[i] = me.target_lane_index[2]
    if me.enable_lane_change:
        change_lane_policy(snap, i, me, targets, lanes)
        target = me.target_lane_index[2]
    steering = clip(steering_control(snap, i, me, target),
                    -me.MAX_STEERING_ANGLE, me.MAX_STEERING_ANGLE)
    lane = snap.lane[i]
    acceleration = idm_acceleration(snap, me, i, snap.front[lane][i])
    if lane != target:
        acceleration = min(acceleration, idm_acceleration(snap, me, i, snap.front[target][i]))
    acceleration = clip(acceleration, -me.ACC_MAX, me.ACC_MAX)
    me.action = {"steering": steering, "acceleration": acceleration}


def steering_control(snap: Snapshot, i: int, me: IDMVehicle, target: int) -> float:
    """ControlledVehicle.steering_control towards lane `target`."""
    speed = snap.speed[i]
    lane_future_heading = snap.road.heading[target]  # StraightLane.heading_at is constant
    lateral_speed_command = -me.KP_LATERAL * snap.lat[target][i]
    heading_command = np.arcsin(clip(lateral_speed_command / utils.not_zero(speed), -1.0, 1.0))
    heading_ref = lane_future_heading + clip(heading_command, -QUARTER_PI, QUARTER_PI)
    heading_rate_command = me.KP_HEADING * utils.wrap_to_pi(heading_ref - snap.heading[i])
    slip_angle = np.arcsin(clip(me.LENGTH / 2 / utils.not_zero(speed) * heading_rate_command,
                                -1.0, 1.0))
    steering_angle = np.arctan(2 * np.tan(slip_angle))
    return float(clip(steering_angle, -me.MAX_STEERING_ANGLE, me.MAX_STEERING_ANGLE))


def idm_acceleration(snap: Snapshot, me: IDMVehicle, ego: int, front: int) -> float:
    """IDMVehicle.acceleration of `me`'s model for vehicle `ego` behind `front` (-1: None)."""
    if ego < 0:
        return 0
    vehicle = snap.vehicles[ego]
    target_speed = getattr(vehicle, "target_speed", 0)
    lane = snap.lane[ego]
    limit = snap.road.speed_limit[lane]
    if limit is not None:
        target_speed = clip(target_speed, 0, limit)
    acceleration = me.COMFORT_ACC_MAX * (1 - np.power(
        max(snap.speed[ego], 0) / abs(utils.not_zero(target_speed)), me.DELTA))
    if front >= 0:
        d = snap.s[lane][front] - snap.s[lane][ego]  # RoadObject.lane_distance_to
        acceleration -= me.COMFORT_ACC_MAX * np.power(
            desired_gap(snap, me, ego, front) / utils.not_zero(d), 2)
    return acceleration


def desired_gap(snap: Snapshot, me: IDMVehicle, ego: int, front: int) -> float:
    """IDMVehicle.desired_gap (projected) of `me`'s model for `ego` behind `front`."""
    ab = -me.COMFORT_ACC_MAX * me.COMFORT_ACC_MIN
    dv = np.dot(snap.velocity(ego) - snap.velocity(front), snap.direction(ego))
    speed = snap.speed[ego]
    return me.DISTANCE_WANTED + speed * me.TIME_WANTED + speed * dv / (2 * np.sqrt(ab))


def change_lane_policy(snap: Snapshot, i: int, me: IDMVehicle, targets: np.ndarray,
                       lanes: np.ndarray) -> None:
    """IDMVehicle.change_lane_policy: abort a contested lane change, or try MOBIL on a timer."""
    lane, target = snap.lane[i], me.target_lane_index[2]
    if lane != target:
        # someone else not yet on our target lane is also changing into it
        rivals = (targets == target) & (lanes != target)
        rivals[i] = False
        for j in np.flatnonzero(rivals).tolist():
            d = snap.s[lane][j] - snap.s[lane][i]
            if 0 < d < desired_gap(snap, me, i, j):
                me.target_lane_index = me.lane_index
                targets[i] = lane
                break
        return
    if not utils.do_every(me.LANE_CHANGE_DELAY, me.timer):
        return
    me.timer = 0
    road = snap.road
    for side in (lane - 1, lane + 1):
        if not 0 <= side < road.count:
            continue
        s, lat = snap.s[side][i], snap.lat[side][i]
        # AbstractLane.is_reachable_from
        if road.forbidden[side] or not (abs(lat) <= 2 * road.width[side]
                                        and 0 <= s < road.length[side] + road.vehicle_length):
            continue
        if abs(snap.speed[i]) < 1:
            continue
        if mobil(snap, i, me, side):
            me.target_lane_index = road.indices[side]
            targets[i] = side


def mobil(snap: Snapshot, i: int, me: IDMVehicle, side: int) -> bool:
    """IDMVehicle.mobil for a route-less vehicle: is changing to lane `side` worth it?"""
    new_preceding, new_following = snap.front[side][i], snap.rear[side][i]
    new_following_a = idm_acceleration(snap, me, new_following, new_preceding)
    new_following_pred_a = idm_acceleration(snap, me, new_following, i)
    if new_following_pred_a < -me.LANE_CHANGE_MAX_BRAKING_IMPOSED:
        return False
    lane = snap.lane[i]
    old_preceding, old_following = snap.front[lane][i], snap.rear[lane][i]
    self_pred_a = idm_acceleration(snap, me, i, new_preceding)
    self_a = idm_acceleration(snap, me, i, old_preceding)
    old_following_a = idm_acceleration(snap, me, old_following, i)
    old_following_pred_a = idm_acceleration(snap, me, old_following, old_preceding)
    jerk = (self_pred_a - self_a + me.POLITENESS * (
        new_following_pred_a - new_following_a + old_following_pred_a - old_following_a))
    return not jerk < me.LANE_CHANGE_MIN_ACC_GAIN
