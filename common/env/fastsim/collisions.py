"""The collision half of Road.step: RoadObject.handle_collisions over all vehicle pairs.

A pair reaches upstream's own `handle_collisions`, in upstream's (i, j > i) order, unless the
arrays prove upstream would leave it without effect:

1. broad phase: the centres are farther apart than RoadObject._is_colliding's bounding-circle
   pre-check (half the summed diagonals plus the first vehicle's travel);
2. a separating axis between the rectangle of the first vehicle swept by the relative
   displacement and the rectangle of the second, i.e. utils.are_polygons_intersecting would
   return will_intersect = False (and so intersecting = False).

Both proofs keep a MARGIN far above the rounding error of either computation, so a borderline
pair always takes the exact upstream path. Pairs that reach it are rare (vehicles side by side
or touching), so upstream's polygon test is cheap here.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from common.env.fastsim.snapshot import Snapshot

MARGIN = 1e-6  # [m]


@lru_cache(maxsize=8)
def pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """All (i, j > i) index pairs in Road.step's loop order."""
    return np.triu_indices(n, 1)


def handle_collisions(snap: Snapshot, dt: float) -> None:
    """Road.step's all-pairs collision loop for the snapshot's vehicles."""
    vehicles = snap.vehicles
    i, j = pairs(snap.count)
    checks = np.array([v.check_collisions for v in vehicles])
    collidable = np.array([v.collidable for v in vehicles])
    keep = (checks[i] | checks[j]) & collidable[i] & collidable[j]
    i, j = i[keep], j[keep]
    delta = snap.position[j] - snap.position[i]
    diagonal = np.array([v.diagonal for v in vehicles])
    speed = np.array(snap.speed, dtype=float)
    reach = (diagonal[i] + diagonal[j]) / 2 + speed[i] * dt + MARGIN
    near = np.sqrt(delta[:, 0] ** 2 + delta[:, 1] ** 2) <= reach
    i, j, delta = i[near], j[near], delta[near]
    if not i.size:
        return
    touching = ~separated(snap, i, j, delta, speed, dt)
    for a, b in zip(i[touching].tolist(), j[touching].tolist()):
        vehicles[a].handle_collisions(vehicles[b], dt)


def separated(snap: Snapshot, i: np.ndarray, j: np.ndarray, delta: np.ndarray,
              speed: np.ndarray, dt: float) -> np.ndarray:
    """Per pair: an edge normal separates rectangle i swept by (v_i - v_j) dt from rectangle j
    by more than MARGIN (the separating-axis test of utils.are_polygons_intersecting)."""
    heading = np.array(snap.heading, dtype=float)
    cos, sin = np.cos(heading), np.sin(heading)
    half_length = np.array([v.LENGTH for v in snap.vehicles], dtype=float) / 2
    half_width = np.array([v.WIDTH for v in snap.vehicles], dtype=float) / 2
    rel_x = (speed[i] * cos[i] - speed[j] * cos[j]) * dt
    rel_y = (speed[i] * sin[i] - speed[j] * sin[j]) * dt

    def radius(k: np.ndarray, nx: np.ndarray, ny: np.ndarray) -> np.ndarray:
        return (half_length[k] * np.abs(cos[k] * nx + sin[k] * ny)
                + half_width[k] * np.abs(cos[k] * ny - sin[k] * nx))

    result = np.zeros(i.shape, dtype=bool)
    for k in (i, j):
        for nx, ny in ((cos[k], sin[k]), (-sin[k], cos[k])):
            centre = delta[:, 0] * nx + delta[:, 1] * ny  # j's centre, relative to i's
            ra, rb = radius(i, nx, ny), radius(j, nx, ny)
            sweep = rel_x * nx + rel_y * ny
            low_a, high_a = -ra + np.minimum(sweep, 0), ra + np.maximum(sweep, 0)
            gap = np.maximum(centre - rb - high_a, low_a - (centre + rb))
            result |= gap > MARGIN
    return result
