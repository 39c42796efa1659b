"""The highway-env release comparison: the first differing step and field, and the returns."""

from bench.highway_side import run_job
from bench.highway_versions import compare, first_difference, job
from common.env.fastsim import make_env


def step(obs, reward=1.0, crashed=False):
    return {"obs": obs, "reward": reward, "terminated": crashed, "truncated": False,
            "crashed": crashed, "speed": 20.0}


def test_the_first_step_and_field_where_two_rollouts_part():
    a = [step([0.0, 1.0]), step([0.5, 1.0]), step([0.5, 1.0], reward=0.0)]
    assert first_difference(a, a) is None
    b = [step([0.0, 1.0]), step([0.5, 1.0]), step([0.5, 1.0], reward=0.5)]
    assert first_difference(a, b) == {"step": 2, "field": "reward", "ours": 0.5, "theirs": 0.0}
    assert first_difference(a, a[:2])["field"] == "episode length"
    result = compare({"highway_env": "1.8.2", "episodes": {"zero-s1": a, "random-s1": a}},
                     {"highway_env": "1.12.1", "episodes": {"zero-s1": a, "random-s1": b}})
    assert not result["identical"] and result["mean_return"]["random"] == {"theirs": 2.0, "ours": 2.5}
    assert result["episodes"]["zero-s1"]["first_difference"] is None


def test_the_accelerated_simulator_replays_stock_highway_env_step_for_step():
    import gymnasium as gym
    spec = job("highway-fast-v0", [5])
    for episode in spec["episodes"]:
        episode["actions"] = episode["actions"][:30]
    stock = run_job(spec, make=lambda env_id, config: gym.make(env_id, config=config))
    ours = run_job(spec, make=lambda env_id, config: make_env(env_id, config))
    assert compare(stock, ours)["identical"]
