"""common.env.fastsim, its numpy path and its compiled core, is bit-identical to stock
highway-env.

A stock, a numpy-accelerated and a compiled PomdpEnv run side by side on the same seeds and
actions. At every step s_t, h_t (whose newest slot is o_t), reward, terminated, truncated,
crashed and speed must be exactly equal (np.array_equal / ==), and so must every vehicle's full
state, so a divergence is caught where it starts, not only once it reaches the observation.

112 episodes: both envs, the three POMDP levels, four action sources
(zero, seeded uniform random, a lane-keeping controller, and a trained policy: tests/data/policy.pt,
made by tests/data/make_policy.py). First resets use the constructor seed, the second the env's
running RNG (as the trainer does), later ones an explicit seed. Unit tests pin the two rules that
natural traffic almost never exercises: neighbour-search ties and borderline collision contacts.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import torch
from highway_env import utils
from highway_env.envs.highway_env import HighwayEnv, HighwayEnvFast
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle

from common.algo.networks import SquashedGaussianActor
from common.config import EnvConfig, preset
from common.env.fastsim import collisions, compiled
from common.env.fastsim.compiled import CompiledRoad, core_status
from common.env.fastsim.env import (
    CompiledHighwayEnv,
    CompiledHighwayEnvFast,
    FastHighwayEnv,
    FastHighwayEnvFast,
)
from common.env.fastsim.road import FastRoad
from common.env.pomdp import PomdpEnv, Step, make_highway

ENVS = ("highway-fast-v0", "highway-v0")
LEVELS = ("mild", "moderate", "severe")
SOURCES = ("zero", "random", "lane_keeping", "policy")
# Each action source at two levels, each level under two or more sources: the level changes
# only the observation layer, which every source drives through the same code
SOURCE_LEVELS = [(source, LEVELS[(i + k) % len(LEVELS)]) for i, source in enumerate(SOURCES)
                 for k in (0, 1)]
POLICY = Path(__file__).parent / "data" / "policy.pt"

Source = Callable[[PomdpEnv, np.ndarray], np.ndarray]


# (env.accelerated, env.compiled) of the envs compared: stock first, the reference
SIMULATORS = ((False, False), (True, False), (True, True))


def require_core() -> None:
    core, why = core_status()
    assert core is not None, why  # `make install` builds it; on this machine it must be usable


def env_set(env_id: str, level: str, seed: int, duration: float | None = None
            ) -> tuple[PomdpEnv, ...]:
    """(stock, numpy, compiled) PomdpEnvs of one preset and seed."""
    require_core()
    cfg = preset("bagsac", level=level, env_id=env_id, seed=seed).validate()
    if duration is not None:
        cfg.env.highway_config = {"duration": duration}
    return tuple(PomdpEnv(dataclasses.replace(cfg.env, accelerated=a, compiled=c), cfg.pomdp, seed)
                 for a, c in SIMULATORS)


def lane_keeping(env: PomdpEnv, _history: np.ndarray) -> np.ndarray:
    """Steer onto the ego's lane centre and hold 25 m/s (ContinuousAction's [-1, 1] units)."""
    ego = env.env.unwrapped.vehicle
    s, lateral = ego.lane.local_coordinates(ego.position)
    heading_error = utils.wrap_to_pi(ego.heading - ego.lane.heading_at(s))
    steering = -0.1 * lateral - 0.8 * heading_error  # [rad]
    return np.clip([0.2 * (25.0 - ego.speed), steering / (np.pi / 4)], -1, 1).astype(np.float32)


def policy_source() -> Source:
    saved = torch.load(POLICY, weights_only=True)
    actor = SquashedGaussianActor(saved["in_dim"], 2, hidden=saved["hidden"],
                                  layers=saved["layers"])
    actor.load_state_dict(saved["state_dict"])

    @torch.no_grad()
    def act(_env: PomdpEnv, history: np.ndarray) -> np.ndarray:
        return actor.deterministic(torch.from_numpy(history)[None])[0].numpy()
    return act


def make_source(name: str, seed: int) -> Source:
    if name == "zero":
        return lambda _env, _history: np.zeros(2, dtype=np.float32)
    if name == "random":
        rng = np.random.default_rng(seed)
        return lambda _env, _history: rng.uniform(-1, 1, 2).astype(np.float32)
    if name == "lane_keeping":
        return lane_keeping
    return policy_source()


def vehicle_states(env: PomdpEnv) -> list[tuple]:
    """Every vehicle's dynamic state, behaviour state and last action."""
    return [(v.position.tolist(), float(v.heading), v.speed, v.crashed, v.lane_index,
             getattr(v, "target_lane_index", None), getattr(v, "timer", None),
             {k: float(a) for k, a in v.action.items()})
            for v in env.env.unwrapped.road.vehicles]


def assert_same_step(a: Step, b: Step, where: str) -> None:
    assert np.array_equal(a.state, b.state), f"s_t differs at {where}"
    assert np.array_equal(a.history, b.history), f"h_t / o_t differs at {where}"
    outcome = ("reward", "terminated", "truncated", "crashed", "speed", "blind")
    assert [getattr(a, k) for k in outcome] == [getattr(b, k) for k in outcome], \
        f"step outcome differs at {where}"


@dataclasses.dataclass
class Tally:
    steps: int = 0
    crashed_vehicles: int = 0
    lane_changes: int = 0  # an IDM vehicle taking a new target lane
    ends: list[str] = dataclasses.field(default_factory=list)  # "crashed" / "truncated" / "other"


def compare_episode(stock: PomdpEnv, fast: PomdpEnv | tuple[PomdpEnv, ...], source: Source,
                    seed: int | None, name: str, extra_steps: int = 0) -> Tally:
    """Reset every env, step them with the same actions to the episode's end (and
    `extra_steps` beyond it) and assert each equals the stock env exactly all along."""
    others = fast if isinstance(fast, tuple) else (fast,)
    s0, h0 = stock.reset(seed)
    for env in others:
        s1, h1 = env.reset(seed)
        assert np.array_equal(s0, s1) and np.array_equal(h0, h1), f"reset differs in {name}"
        assert vehicle_states(stock) == vehicle_states(env), f"scenario differs in {name}"
    tally, history, after_end = Tally(), h0, None
    targets = [getattr(v, "target_lane_index", None) for v in stock.env.unwrapped.road.vehicles]
    while after_end is None or after_end < extra_steps:
        action = source(stock, history)
        a = stock.step(action)
        where = f"{name} step {tally.steps}"
        expected = vehicle_states(stock)
        for env in others:
            assert_same_step(a, env.step(action), where)
            assert vehicle_states(env) == expected, f"vehicle state differs at {where}"
        tally.steps += 1
        history = a.history
        vehicles = stock.env.unwrapped.road.vehicles
        now = [getattr(v, "target_lane_index", None) for v in vehicles]
        tally.lane_changes += sum(t is not None and t != u for t, u in zip(now, targets))
        targets = now
        tally.crashed_vehicles = sum(v.crashed for v in vehicles)
        if after_end is not None:
            after_end += 1
        elif a.terminated or a.truncated:
            after_end = 0
            tally.ends.append("crashed" if a.crashed else "truncated" if a.truncated else "other")
    return tally


def run_case(env_id: str, level: str, source_name: str, seed: int, episodes: int,
             duration: float | None) -> Tally:
    """`episodes` compared episodes: the constructor seed, then the env's running RNG, then an
    explicit seed for each later one."""
    stock, *fast = env_set(env_id, level, seed, duration)
    source = make_source(source_name, seed)
    total = Tally()
    for episode in range(episodes):
        reset_seed = seed + 100 + episode if episode >= 2 else None
        tally = compare_episode(stock, tuple(fast), source, reset_seed,
                                f"{env_id}/{level}/{source_name} episode {episode}")
        total.steps += tally.steps
        total.crashed_vehicles += tally.crashed_vehicles
        total.lane_changes += tally.lane_changes
        total.ends += tally.ends
    for env in (stock, *fast):
        env.close()
    return total


@pytest.mark.slow
@pytest.mark.parametrize("source, level", SOURCE_LEVELS)
def test_highway_fast_matches_stock(level, source):
    """40 episodes: 2 full-length (30 s) at the severe level, 6 of 5 s otherwise."""
    seed = 11 * LEVELS.index(level) + SOURCES.index(source)
    severe = level == "severe"
    tally = run_case("highway-fast-v0", level, source, seed, episodes=2 if severe else 6,
                     duration=None if severe else 5)
    assert tally.steps >= (2 * 10 if severe else 6 * 5)


@pytest.mark.slow
@pytest.mark.parametrize("source, level", SOURCE_LEVELS)
def test_highway_matches_stock_in_short_episodes(level, source):
    """32 episodes: 2 of 3 s (15 policy steps, 45 simulation frames) and 2 of 1 s."""
    seed = 50 + 11 * LEVELS.index(level) + SOURCES.index(source)
    tally = run_case("highway-v0", level, source, seed, episodes=2, duration=3)
    tally_short = run_case("highway-v0", level, source, seed + 7, episodes=2, duration=1)
    assert tally.steps >= 2 * 5 and tally_short.steps >= 2 * 2


@pytest.mark.slow
@pytest.mark.parametrize("level, source, seed, end", [("severe", "random", 3, "truncated"),
                                                      ("moderate", "zero", 4, "crashed")])
def test_highway_matches_stock_over_a_full_episode(level, source, seed, end):
    """Full-length (40 s) highway-v0 episodes, one to the time limit."""
    tally = run_case("highway-v0", level, source, seed, episodes=1, duration=None)
    assert tally.ends == [end] and tally.lane_changes > 0


@pytest.mark.parametrize("env_id, seed", [("highway-fast-v0", 0), ("highway-v0", 2)])
def test_collisions_match_stock_through_and_after_a_crash(env_id, seed):
    """Full throttle into traffic until the ego crashes, then 10 more steps of crashed-vehicle
    dynamics (impacts, braking to a stop), all compared."""
    stock, *fast = env_set(env_id, "moderate", seed)
    tally = compare_episode(stock, tuple(fast), lambda _env, _h: np.array([1.0, 0.0], np.float32), None,
                            f"{env_id} crash", extra_steps=10)
    assert stock.env.unwrapped.vehicle.crashed and tally.crashed_vehicles >= 2


@pytest.mark.parametrize("env_id", ENVS)
def test_mobil_lane_changes_match_stock(env_id):
    """Other vehicles take new target lanes (MOBIL, and aborted contested changes)."""
    stock, *fast = env_set(env_id, "mild", 5, duration=4)
    tally = compare_episode(stock, tuple(fast), lane_keeping, None, f"{env_id} lane changes")
    assert tally.lane_changes >= 1


def scene(rng: np.random.Generator, vehicles: int, spread: float) -> FastRoad:
    """IDM vehicles at random positions, headings and speeds, crowded on a 3-lane road."""
    road = FastRoad(network=RoadNetwork.straight_road_network(3), np_random=rng)
    for _ in range(vehicles):
        position = [rng.uniform(0, spread), rng.uniform(-2, 10)]
        road.vehicles.append(IDMVehicle(road, position, heading=rng.normal(0, 0.3),
                                        speed=rng.uniform(0, 35)))
    return road


def contact_scene(rng: np.random.Generator, trial: int) -> tuple[FastRoad, FastRoad]:
    """A crowded scene (every third one with two rectangles exactly touching bumper to
    bumper) and a copy resolved by upstream's all-pairs collision loop."""
    road = scene(rng, vehicles=8, spread=30.0)
    if trial % 3 == 0:
        a, b = road.vehicles[:2]
        a.heading = b.heading = 0.0
        b.position = a.position + np.array([a.LENGTH, 0.0])
    reference = copy.deepcopy(road)
    for i, vehicle in enumerate(reference.vehicles):
        for other in reference.vehicles[i + 1:]:
            vehicle.handle_collisions(other, 1 / 15)
    return road, reference


def test_neighbour_search_keeps_upstream_tie_rules():
    """Equal longitudinal coordinates and on-lane boundaries: Road.neighbour_vehicles' scan
    order decides, and the snapshot tables must agree with it on every (vehicle, lane)."""
    road = FastRoad(network=RoadNetwork.straight_road_network(3), np_random=np.random.default_rng())
    spots = [(10.0, 0.0), (10.0, 0.5), (20.0, 0.0), (10.0, -0.5), (20.0, 3.0), (20.0, 1.0),
             (-5.0, 4.0), (30.0, 7.0), (30.0, 11.0), (30.0, 11.000001), (0.0, 4.0), (20.0, 4.0)]
    road.vehicles = [IDMVehicle(road, spot, speed=20.0) for spot in spots]
    lanes = road.network.all_side_lanes(road.vehicles[0].lane_index)
    for vehicle in road.vehicles:
        for lane in lanes:
            assert road.neighbour_vehicles(vehicle, lane) == Road.neighbour_vehicles(
                road, vehicle, lane)


def test_collision_filter_never_drops_a_contact():
    """Crowded random scenes plus exactly touching pairs: the broad phase and the separating-axis
    filter must leave crash flags and impacts exactly as upstream's all-pairs loop does."""
    rng = np.random.default_rng(0)
    contacts = 0
    for trial in range(300):
        road, reference = contact_scene(rng, trial)
        collisions.handle_collisions(road.snapshot(), 1 / 15)
        for mine, theirs in zip(road.vehicles, reference.vehicles):
            assert mine.crashed == theirs.crashed
            assert (mine.impact is None) == (theirs.impact is None)
            if mine.impact is not None:
                assert np.array_equal(mine.impact, theirs.impact)
        contacts += sum(v.crashed for v in road.vehicles)
    assert contacts > 100


def test_accelerated_and_compiled_flags_pick_the_env_class():
    require_core()
    for env_id, stock_cls, fast_cls, compiled_cls in (
            ("highway-v0", HighwayEnv, FastHighwayEnv, CompiledHighwayEnv),
            ("highway-fast-v0", HighwayEnvFast, FastHighwayEnvFast, CompiledHighwayEnvFast)):
        stock = make_highway(EnvConfig(env_id=env_id, accelerated=False)).unwrapped
        assert type(stock) is stock_cls
        fast = make_highway(EnvConfig(env_id=env_id, compiled=False)).unwrapped
        assert type(fast) is fast_cls and type(fast.road) is FastRoad
        compiled = make_highway(EnvConfig(env_id=env_id)).unwrapped
        assert type(compiled) is compiled_cls
        compiled.reset(seed=0)
        assert type(compiled.road) is CompiledRoad


def test_a_vehicle_moved_between_steps_is_read_back_once_invalidated():
    """A step reads back only the vehicles the action set; after `road.invalidate()` it reads
    them all, so a vehicle moved between steps moves in the compiled env as in the numpy one."""
    require_core()
    envs = [make_highway(EnvConfig(env_id="highway-fast-v0", compiled=c)).unwrapped
            for c in (False, True)]
    action = np.array([0.3, -0.1], dtype=np.float32)
    for env in envs:
        env.reset(seed=3)
        env.step(action)
        other = env.road.vehicles[1]
        other.position = other.position + np.array([4.0, 0.0])
        other.speed += 3.0
        if isinstance(env.road, CompiledRoad):
            env.road.invalidate()
        for _ in range(3):
            env.step(action)
    assert road_states(envs[1].road) == road_states(envs[0].road)


@pytest.mark.parametrize("env_id", ENVS)
def test_raw_kinematics_match_stock_and_are_in_metres(env_id):
    """env.normalize=false (the paper's "raw" features read literally) is mirrored too."""
    cfg = preset("bagsac", level="severe", env_id=env_id, seed=4).validate()
    cfg.env.normalize, cfg.env.highway_config = False, {"duration": 6}
    stock, *fast = (PomdpEnv(dataclasses.replace(cfg.env, accelerated=a, compiled=c), cfg.pomdp, 4)
                    for a, c in SIMULATORS)
    tally = compare_episode(stock, tuple(fast), make_source("random", 4), None, f"{env_id} raw")
    state, _ = fast[-1].reset(5)
    ego_vx = state.reshape(5, 5)[0, 3]
    assert tally.steps > 0 and 15.0 < ego_vx < 40.0  # m/s, not a normalised value in [-1, 1]


def compiled_scene(rng: np.random.Generator, vehicles: int, spread: float, length: float = 10000
                   ) -> tuple[Road, CompiledRoad]:
    """The same crowded IDM scene on a stock Road and on a CompiledRoad."""
    network = RoadNetwork.straight_road_network(3, length=length)
    stock = Road(network=network, np_random=np.random.default_rng(0))
    for _ in range(vehicles):
        position = [rng.uniform(0, spread), rng.uniform(-2, 10)]
        stock.vehicles.append(IDMVehicle(stock, position, heading=rng.normal(0, 0.1),
                                         speed=rng.uniform(5, 35)))
    compiled = CompiledRoad(network=network, np_random=np.random.default_rng(0))
    compiled.vehicles = copy.deepcopy(stock.vehicles)
    for vehicle in compiled.vehicles:
        vehicle.road = compiled
    return stock, compiled


def road_states(road: Road) -> list[tuple]:
    return [(v.position.tolist(), float(v.heading), v.speed, v.crashed, v.lane_index,
             getattr(v, "target_lane_index", None), getattr(v, "timer", None),
             None if v.impact is None else v.impact.tolist(),
             {k: float(a) for k, a in v.action.items()}) for v in road.vehicles]


def test_compiled_frames_match_stock_at_lane_ends_and_through_contacts():
    """Frames on a short crowded road, against stock Road.act/step: vehicles past their lane's
    end (upstream's follow_road) and contacts (upstream's handle_collisions, out of the core)."""
    require_core()
    rng = np.random.default_rng(1)
    lane_ends = crashes = 0
    for trial in range(6):
        stock, compiled = compiled_scene(rng, vehicles=12, spread=40.0, length=60.0)
        for frame in range(45):
            ends = sum(v.lane.after_end(v.position) for v in stock.vehicles if not v.crashed)
            stock.act()
            stock.step(1 / 15)
            compiled.load()
            compiled.frame(1 / 15)
            compiled.store()
            assert road_states(compiled) == road_states(stock), f"trial {trial} frame {frame}"
            lane_ends += ends
        crashes += sum(v.crashed for v in stock.vehicles)
    assert lane_ends > 0 and crashes > 0


def test_compiled_collision_filter_never_drops_a_contact():
    """The core's broad phase and separating-axis filter keep every pair upstream's all-pairs
    loop would act on (crowded scenes, bumper-to-bumper pairs included)."""
    require_core()
    rng = np.random.default_rng(0)
    contacts = 0
    for trial in range(300):
        road, reference = contact_scene(rng, trial)
        compiled = CompiledRoad(network=road.network, vehicles=road.vehicles,
                                np_random=np.random.default_rng(0))
        compiled.load()
        for a, b in compiled.core.collision_candidates(1 / 15):
            road.vehicles[a].handle_collisions(road.vehicles[b], 1 / 15)
        for mine, theirs in zip(road.vehicles, reference.vehicles):
            assert mine.crashed == theirs.crashed, f"trial {trial}"
            assert (mine.impact is None) == (theirs.impact is None), f"trial {trial}"
            if mine.impact is not None:
                assert np.array_equal(mine.impact, theirs.impact), f"trial {trial}"
        contacts += sum(v.crashed for v in road.vehicles)
    assert contacts > 100


def test_compiled_neighbour_tables_keep_upstream_tie_rules():
    require_core()
    road = CompiledRoad(network=RoadNetwork.straight_road_network(3),
                        np_random=np.random.default_rng())
    spots = [(10.0, 0.0), (10.0, 0.5), (20.0, 0.0), (10.0, -0.5), (20.0, 3.0), (20.0, 1.0),
             (-5.0, 4.0), (30.0, 7.0), (30.0, 11.0), (30.0, 11.000001), (0.0, 4.0), (20.0, 4.0)]
    road.vehicles = [IDMVehicle(road, spot, speed=20.0) for spot in spots]
    road.load()
    front, rear = road.core.neighbours()
    lanes = road.network.all_side_lanes(road.vehicles[0].lane_index)
    for i, vehicle in enumerate(road.vehicles):
        for k, lane in enumerate(lanes):
            ahead, behind = Road.neighbour_vehicles(road, vehicle, lane)
            assert front[k][i] == (-1 if ahead is None else road.vehicles.index(ahead))
            assert rear[k][i] == (-1 if behind is None else road.vehicles.index(behind))


def test_core_primitives_are_checked_bit_for_bit(monkeypatch):
    """The probe passes here, and catches one ulp of difference in any primitive."""
    core, _ = core_status()
    assert core is not None and all(compiled.probe(core).values())

    class OffByOneUlp:
        def __init__(self, name: str):
            self.name = name

        def probe(self, name, a, b):
            out = np.array(core.probe(name, a, b))
            if name == self.name:
                out[7] = np.nextafter(out[7], np.inf)
            return out.tolist()

    for name in ("sin", "power", "dot", "remainder"):
        result = compiled.probe(OffByOneUlp(name))
        assert [k for k, ok in result.items() if not ok] == [name]


def test_a_stale_or_missing_core_falls_back_to_numpy_with_one_line(monkeypatch, caplog):
    from common.env.fastsim import env as fast_env
    compiled.core_status.cache_clear()
    monkeypatch.setattr(compiled, "source_hash", lambda: "not-the-built-one")
    monkeypatch.setattr(fast_env, "_warned", [])
    try:
        core, why = compiled.core_status()
        assert core is None and "stale" in why and "make install" in why
        with caplog.at_level("WARNING"):
            fast = make_highway(EnvConfig(env_id="highway-fast-v0")).unwrapped
            make_highway(EnvConfig(env_id="highway-fast-v0"))
        assert type(fast) is FastHighwayEnvFast
        lines = [r.getMessage() for r in caplog.records]
        assert len(lines) == 1 and "\n" not in lines[0] and "env.compiled=false" in lines[0]
    finally:
        compiled.core_status.cache_clear()


@pytest.mark.parametrize("env_id", ENVS)
def test_blackout_spells_match_stock(env_id):
    """The blackout mode's spells (above the simulator) give the same steps on every path."""
    cfg = preset("bagsac", level="mild", env_id=env_id, seed=6).validate()
    cfg.pomdp.occlusion_mode, cfg.pomdp.mean_clear_steps, cfg.pomdp.mean_blind_steps = \
        "blackout", 6.0, 3.0
    cfg.env.highway_config = {"duration": 4}
    stock, *fast = (PomdpEnv(dataclasses.replace(cfg.env, accelerated=a, compiled=c), cfg.pomdp, 6)
                    for a, c in SIMULATORS)
    tally = compare_episode(stock, tuple(fast), make_source("random", 6), None,
                            f"{env_id} blackout")
    assert tally.steps > 0
