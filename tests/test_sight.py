"""Line-of-sight occlusion: a vehicle hidden exactly while a nearer one stands between it and
the ego, in the geometry and in a real highway-env episode."""

import numpy as np

from common.env.pomdp import PomdpEnv, in_metres
from common.env.sight import hidden_by_nearer, segment_hits_box
from tests.conftest import small_config


def rows(*vehicles):
    """Kinematics rows: the ego at the origin, then (x, y) of each other vehicle, in metres."""
    out = np.zeros((1 + len(vehicles), 5))
    out[:, 0] = 1.0
    out[1:, 1:3] = vehicles
    return out


def test_a_car_ahead_in_the_lane_hides_the_one_behind_it_and_no_other():
    # ahead at 10 m; 30 m ahead in the same lane (hidden); 30 m ahead two lanes over (seen);
    # 8 m behind (seen: nothing between)
    assert list(hidden_by_nearer(rows((10, 0), (30, 0.5), (30, 8.0), (-8, 0)))) == [
        False, False, True, False, False]
    assert list(hidden_by_nearer(rows((30, 0.5), (10, 0)))) == [False, True, False]  # any row order
    absent = rows((10, 0), (30, 0))
    absent[1, 0] = 0.0  # an empty row blocks nothing
    assert not hidden_by_nearer(absent).any()


def test_the_segment_box_test_at_its_edges():
    assert segment_hits_box(np.array([20.0, 0.0]), np.array([10.0, 0.9]))  # grazes inside
    assert not segment_hits_box(np.array([20.0, 0.0]), np.array([10.0, 1.1]))  # just clear
    assert not segment_hits_box(np.array([20.0, 0.0]), np.array([25.0, 0.0]))  # beyond the end


def test_a_sight_episode_hides_exactly_the_blocked_rows(tmp_path):
    cfg = small_config("bagsac", tmp_path)
    cfg.pomdp.occlusion_mode = "sight"
    cfg.pomdp.noise_std = 0.0
    env = PomdpEnv(cfg.env, cfg.pomdp, seed=3)
    env.reset()
    hidden_steps = 0
    for _ in range(40):
        out = env.step(np.zeros(2, dtype=np.float32))
        state = out.state.reshape(cfg.env.observed_vehicles, -1)
        observed = out.history[-state.size:].reshape(state.shape)
        blocked = hidden_by_nearer(in_metres(env.env.unwrapped.observation_type, state))
        assert np.array_equal(env.obs_model.occluded, blocked)
        assert not observed[blocked].any() and np.array_equal(observed[~blocked], state[~blocked])
        hidden_steps += int(blocked.any())
        if out.terminated or out.truncated:
            break
    assert hidden_steps > 0  # dense traffic: some car is behind another
