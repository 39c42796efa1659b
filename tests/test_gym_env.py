"""The occluded highway as a Gymnasium env: spaces, the checker, vector envs, the privileged
state in info, and a library's SAC learning on it."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from common.config import ConfigError
from common.env.gym_env import ENV_ID, HighwayPOMDPEnv


def test_it_passes_gymnasiums_checker_with_the_history_as_observation():
    env = gym.make(ENV_ID, level="severe", history=3, env_id="highway-fast-v0")
    assert env.observation_space.shape == (3 * 25,) and env.action_space.shape == (2,)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and info["state"].shape == (25,)
    again, _ = env.reset(seed=3)
    assert np.array_equal(obs, again)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and {"state", "blind", "crashed", "speed"} <= set(info)
    assert not obs[:25].any() and obs[25:50].any()  # h_1 = (zero padding, o_0, o_1)
    env.close()


def test_the_module_path_id_and_a_vector_of_envs():
    envs = gym.vector.SyncVectorEnv([lambda: gym.make(
        "common.env.gym_env:bagsac/HighwayPOMDP-v0", level="blackout", env_id="highway-fast-v0")
        for _ in range(2)])
    obs, _ = envs.reset(seed=[1, 2])
    assert obs.shape == (2, 75)
    obs, rewards, *_ = envs.step(envs.action_space.sample())
    assert rewards.shape == (2,) and envs.envs[0].unwrapped.pomdp.occlusion_mode == "blackout"
    envs.close()


def test_a_bad_field_names_itself():
    with pytest.raises(ConfigError, match="pomdp.history_length|history_length"):
        HighwayPOMDPEnv(history=0)
    with pytest.raises(TypeError, match="no field 'nosie_std'"):
        HighwayPOMDPEnv(nosie_std=0.1)


@pytest.mark.slow
def test_stable_baselines3_sac_trains_on_it():
    import stable_baselines3 as sb3

    env = gym.make(ENV_ID, level="severe", env_id="highway-fast-v0")
    model = sb3.SAC("MlpPolicy", env, learning_starts=100, batch_size=64, seed=0, verbose=0)
    model.learn(total_timesteps=300)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(action) and model.num_timesteps == 300
