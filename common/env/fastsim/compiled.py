"""The compiled simulator: FastRoad and FastKinematicObservation with their frames and
observation run by the C++ core (core.cpp, built by `make install`).

The vehicles' Python objects hold the state between env steps, as the core stored it at the end
of the step, so rewards, termination and everything else upstream reads the same objects.
`CompiledEnvMixin._simulate` reads back into the core only what changed since (the vehicles
the action set), runs the frames there and stores the state back. Contacts,
which are rare, leave the core mid-step for upstream's own code: pairs the collision filter
cannot prove apart go to RoadObject.handle_collisions.

`core_status()` says whether the core can be used here: built, from the current source, and
bit-identical to numpy on every primitive it uses (checked once per process).
"""

from __future__ import annotations

import functools
import operator
from types import ModuleType
from typing import Any

import numpy as np

from common.env.fastsim.corefile import source_hash
from common.env.fastsim.observation import FEATURES, FastKinematicObservation
from common.env.fastsim.road import FastRoad
from common.env.fastsim.snapshot import vehicle_kind


@functools.cache
def core_status() -> tuple[ModuleType | None, str]:
    """(the `_core` module, "") where it can be used, else (None, one line saying why)."""
    try:
        from common.env.fastsim import _core
    except ImportError as e:
        return None, f"the compiled simulator is not built ({e}); `make install` builds it"
    if _core.SOURCE_HASH != source_hash():
        return None, "the compiled simulator is stale (core.cpp changed); `make install` rebuilds it"
    differs = [name for name, ok in probe(_core).items() if not ok]
    if differs:
        return None, (f"the compiled simulator's {', '.join(differs)} differ from numpy's on this "
                      f"machine, so it could not be bit-identical")
    return _core, ""


def probe(core: ModuleType) -> dict[str, bool]:
    """Per primitive: the core's results equal numpy's bit for bit (signed zeros included) on
    seeded inputs, through numpy's array loops and its scalar path."""
    rng = np.random.default_rng(0)
    angles = np.concatenate([rng.uniform(-4, 4, 3000), rng.normal(0, 1e-3, 300),
                             [0.0, -0.0, np.pi / 4, -np.pi / 4, np.pi, 1e-300]])
    unit = np.clip(angles / 4, -1, 1)
    base = np.concatenate([rng.uniform(0, 3, 1000), [0.0, 1.0]])
    exponent = rng.choice([2.0, 0.5, -1.0, 1.0, 0.0, 4.0, *rng.uniform(3.5, 4.5, 8)], base.size)
    dividend = rng.uniform(-10, 10, 1000)
    vectors = np.concatenate([rng.normal(0, 10, 2000), [0.0, -0.0, -0.0, 0.0]])
    others = np.concatenate([rng.normal(0, 10, 2000), [1.0, 0.0, 0.0, -1.0]])
    cases = {
        "sin": (np.sin, angles, None), "cos": (np.cos, angles, None),
        "tan": (np.tan, angles, None), "arctan": (np.arctan, 10 * angles, None),
        "arcsin": (np.arcsin, unit, None), "sqrt": (np.sqrt, np.abs(angles) * 100, None),
        "power": (np.power, base, exponent),
        "remainder": (np.remainder, dividend, np.full(dividend.size, 2 * np.pi)),
    }
    result = {}
    for name, (ufunc, a, b) in cases.items():
        arrays = ufunc(a) if b is None else ufunc(a, b)
        scalars = np.array([ufunc(np.float64(x)) if b is None else ufunc(np.float64(x), y)
                            for x, y in zip(a[:300], (b if b is not None else a)[:300])])
        ours = np.array(core.probe(name, a.tolist(), [] if b is None else b.tolist()))
        result[name] = same_bits(ours, arrays) and same_bits(ours[:300], scalars)
    pairs_a, pairs_b = vectors.reshape(-1, 2), others.reshape(-1, 2)
    reference = np.array([np.dot(x, y) for x, y in zip(pairs_a, pairs_b)])
    result["dot"] = same_bits(np.array(core.probe("dot", vectors.tolist(), others.tolist())),
                              reference)
    return result


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


class CompiledRoad(FastRoad):
    """FastRoad whose frames run in the C++ core while `CompiledEnvMixin._simulate` holds the
    vehicles' state there; outside a step it behaves as FastRoad (the numpy path)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        core, why = core_status()
        if core is None:
            raise RuntimeError(why)
        g = self.geometry
        self.core = core.Core(
            g.start_x.tolist(), g.start_y.tolist(), g.length.tolist(), g.width.tolist(),
            g.heading.tolist(), [np.nan if v is None else float(v) for v in g.speed_limit],
            g.forbidden, g.vehicle_length, list(g.indices), list(g.lanes))
        self._members: tuple = ()
        self._synced = False  # the core holds the vehicles' current state
        self._contacts = core.CONTACTS

    def load(self, changed: list | None = None) -> None:
        """The vehicles' state into the core (their constants too, if the vehicles changed).
        `changed`: where the core already holds every vehicle's current state (`_synced`),
        only these vehicles are read again: the ones an action has just set."""
        vehicles = self.vehicles
        if self.objects or self.record_history:
            self.snapshot()  # raises UnsupportedScene
        if len(vehicles) != len(self._members) or not all(map(operator.is_, vehicles,
                                                              self._members)):
            self.core.set_vehicles(vehicles, [vehicle_kind(v) for v in vehicles])
            self._members = tuple(vehicles)
        elif changed is not None and self._synced:
            try:  # vehicles compare by identity; the controlled ones come first
                rows = [vehicles.index(v) for v in changed]
            except ValueError:  # a controlled vehicle off the road: read them all
                rows = None
            if rows is not None:
                self.core.load_rows(vehicles, rows)
                return
        self.core.load(vehicles)
        self._synced = True

    def store(self) -> None:
        """The core's state back into the vehicles; the numpy snapshot is stale from now on."""
        self.core.store(self.vehicles)
        self._version += 1
        self._synced = True

    def invalidate(self) -> None:
        """The vehicles were changed outside an env step: the next step reads them all."""
        self._synced = False

    def sync(self) -> None:
        """Make sure the core holds the vehicles' current state (after a reset, say)."""
        if not self._synced or len(self.vehicles) != len(self._members):
            self.load()

    def frame(self, dt: float) -> None:
        """One frame (Road.act, then Road.step) on the loaded state."""
        if self.core.frame(dt) != self._contacts:
            return
        self.store()
        vehicles = self.vehicles
        for a, b in self.core.contacts():
            vehicles[a].handle_collisions(vehicles[b], dt)
        self.load()

    def act(self) -> None:
        """Road.act on the numpy path (the vehicles' objects hold the state)."""
        self._synced = False
        super().act()

    def step(self, dt: float) -> None:
        """Road.step on the numpy path (the vehicles' objects hold the state)."""
        self._synced = False
        super().step(dt)


class CompiledKinematicObservation(FastKinematicObservation):
    """FastKinematicObservation computed by the core from its copy of the vehicles' state."""

    def __init__(self, env: Any, **kwargs: Any) -> None:
        super().__init__(env, **kwargs)
        if self.space().dtype != np.float32:
            raise ValueError("the compiled observation is float32, as highway-env's Kinematics")
        self._features = [FEATURES.index(f) for f in self.features]
        self._ranges: list[float] | None = None  # (low, high) per feature, NaN: not normalised

    def observe(self) -> np.ndarray:
        """KinematicObservation.observe, the same float32 array."""
        road = self.env.road
        if not road:
            return np.zeros(self.space().shape)
        road.sync()
        if self._ranges is None:
            self._ranges = self.ranges()
        return road.core.observe(road.vehicles.index(self.observer_vehicle), self.vehicles_count,
                                 self.see_behind, self.env.PERCEPTION_DISTANCE, self.absolute,
                                 bool(self.normalize and self.clip), self._features, self._ranges)

    def ranges(self) -> list[float]:
        """normalize_obs's (low, high) of each feature, set once as upstream sets them."""
        ranges = [np.nan] * (2 * len(FEATURES))
        if self.normalize:
            if not self.features_range:
                self.normalize_obs({})  # upstream's defaults for this road
            for feature, (low, high) in self.features_range.items():
                if feature in FEATURES[1:]:
                    k = FEATURES.index(feature)
                    ranges[2 * k], ranges[2 * k + 1] = float(low), float(high)
        return ranges


class CompiledEnvMixin:
    """AbstractEnv._simulate with the frames in the core: the action is applied where upstream
    applies it, then the state is loaded, the frames run, and it is stored back.

    Between env steps the core keeps the state it stored, so a step reads back only the
    vehicles the action set (the controlled ones). Code that changes another vehicle between
    steps must say so with `env.road.invalidate()`; a reset, or a new vehicle list, reloads
    everything by itself."""

    road_class = CompiledRoad
    observation_class = CompiledKinematicObservation
    road: CompiledRoad

    def _simulate(self, action: Any = None) -> None:
        frames = int(self.config["simulation_frequency"] // self.config["policy_frequency"])
        dt = 1 / self.config["simulation_frequency"]
        road, loaded = self.road, False
        for frame in range(frames):
            if action is not None and not self.config["manual_control"] \
                    and self.steps % frames == 0:
                if loaded:
                    road.store()
                self.action_type.act(action)
                road.load(changed=self.controlled_vehicles)
                loaded = True
            if not loaded:
                road.load()
                loaded = True
            road.frame(dt)
            self.steps += 1
            if frame < frames - 1 and self.viewer is not None:
                road.store()
                loaded = False
                self._automatic_rendering()
        if loaded:
            road.store()
        self.enable_auto_render = False

