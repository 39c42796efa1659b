"""Line-of-sight occlusion (`pomdp.occlusion_mode=sight`): a vehicle is hidden while a nearer
one stands between it and the ego, as a car emerging from behind a truck or from a blind
intersection. Geometry in metres, relative to the ego at the origin; each vehicle an
axis-aligned box of highway-env's size."""

from __future__ import annotations

import numpy as np

VEHICLE_HALF = (2.5, 1.0)  # highway-env's Vehicle.LENGTH / 2 and WIDTH / 2, in metres


def segment_hits_box(end: np.ndarray, centre: np.ndarray, half=VEHICLE_HALF) -> bool:
    """Whether the segment from the origin to `end` crosses the box around `centre` (slabs)."""
    t0, t1 = 0.0, 1.0
    for k in range(2):
        lo, hi, d = centre[k] - half[k], centre[k] + half[k], end[k]
        if abs(d) < 1e-12:
            if not lo <= 0.0 <= hi:
                return False
            continue
        a, b = sorted((lo / d, hi / d))
        t0, t1 = max(t0, a), min(t1, b)
        if t0 > t1:
            return False
    return True


def hidden_by_nearer(rows: np.ndarray) -> np.ndarray:
    """Per Kinematics row (presence, x, y, ... with x, y in metres relative to the ego in rows
    1..): whether a present, nearer vehicle blocks the ego's line to it. Row 0 (the ego) and
    empty rows are never hidden."""
    present = rows[:, 0] > 0.5
    present[0] = False
    xy = rows[:, 1:3]
    distance = np.hypot(xy[:, 0], xy[:, 1])
    hidden = np.zeros(len(rows), dtype=bool)
    for j in np.flatnonzero(present):
        blockers = np.flatnonzero(present & (distance < distance[j]))
        hidden[j] = any(segment_hits_box(xy[j], xy[i]) for i in blockers)
    return hidden
