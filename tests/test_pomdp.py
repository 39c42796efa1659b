"""The POMDP wrapper: occlusion and noise statistics, Markov bursts, history, seeding."""

import numpy as np
import pytest

from common.config import POMDP_LEVELS, EnvConfig, PomdpConfig
from common.env.pomdp import History, ObservationModel, PomdpEnv

ROWS, FEATURES = 5, 5


def full_state(rng) -> np.ndarray:
    state = rng.uniform(-1, 1, size=(ROWS, FEATURES)).astype(np.float32)
    state[:, 0] = 1.0  # every vehicle present
    return state


@pytest.mark.parametrize("level", ["mild", "moderate", "severe"])
def test_iid_occlusion_rate_and_noise_sigma_at_each_level(level, rng):
    sigma, p = POMDP_LEVELS[level]
    model = ObservationModel(PomdpConfig(level=level), ROWS, rng)
    model.reset()
    occluded, residuals = [], []
    for _ in range(20_000):
        state = full_state(rng)
        obs = model.observe(state)
        hidden = np.all(obs == 0.0, axis=1)
        assert not hidden[0], "the ego row is never occluded"
        occluded.append(hidden[1:])
        visible = ~hidden
        assert np.all(obs[visible, 0] == 1.0), "presence stays clean on visible rows"
        residuals.append((obs[visible, 1:] - state[visible, 1:]).ravel())
    rate = np.mean(occluded)
    assert rate == pytest.approx(p, abs=0.01)
    res = np.concatenate(residuals)
    assert res.std() == pytest.approx(sigma, rel=0.03)
    assert abs(res.mean()) < 5 * sigma / np.sqrt(res.size)


def test_empty_rows_get_no_noise(rng):
    model = ObservationModel(PomdpConfig(level="severe"), ROWS, rng)
    model.reset()
    state = full_state(rng)
    state[3:] = 0.0  # only two other vehicles around
    for _ in range(100):
        assert np.all(model.observe(state)[3:] == 0.0)


def burst_lengths(flags: np.ndarray) -> list[int]:
    lengths, run = [], 0
    for f in flags:
        if f:
            run += 1
        elif run:
            lengths.append(run)
            run = 0
    return lengths


@pytest.mark.parametrize("p, burst", [(0.25, 4.0), (0.5, 8.0)])
def test_markov_occlusion_keeps_the_rate_and_has_the_burst_length(p, burst, rng):
    cfg = PomdpConfig(level="full", occlusion_prob=p, occlusion_mode="markov",
                      mean_burst_length=burst)
    model = ObservationModel(cfg, ROWS, rng)
    model.reset()
    state = full_state(rng)
    flags = np.array([np.all(model.observe(state) == 0.0, axis=1) for _ in range(100_000)])
    assert not flags[:, 0].any()
    assert flags[:, 1:].mean() == pytest.approx(p, abs=0.02)
    lengths = [n for row in range(1, ROWS) for n in burst_lengths(flags[:, row])]
    assert np.mean(lengths) == pytest.approx(burst, rel=0.05)
    # and the i.i.d. mode at the same rate has bursts of 1 / (1 - p)
    iid = ObservationModel(PomdpConfig(level="full", occlusion_prob=p), ROWS, rng)
    iid_flags = np.array([np.all(iid.observe(state) == 0.0, axis=1) for _ in range(50_000)])
    assert np.mean(burst_lengths(iid_flags[:, 1])) == pytest.approx(1 / (1 - p), rel=0.05)


def test_history_is_zero_padded_and_ordered_oldest_first():
    h = History(length=3, obs_dim=2)
    assert h.push(np.array([1.0, 1.0])).tolist() == [0, 0, 0, 0, 1, 1]
    assert h.push(np.array([2.0, 2.0])).tolist() == [0, 0, 1, 1, 2, 2]
    assert h.push(np.array([3.0, 3.0])).tolist() == [1, 1, 2, 2, 3, 3]
    assert h.push(np.array([4.0, 4.0])).tolist() == [2, 2, 3, 3, 4, 4]
    h.reset()
    assert h.push(np.array([5.0, 5.0])).tolist() == [0, 0, 0, 0, 5, 5]


def short_env(seed=0, level="moderate") -> PomdpEnv:
    env_cfg = EnvConfig(env_id="highway-fast-v0", highway_config={"duration": 2})
    return PomdpEnv(env_cfg, PomdpConfig(level=level, history_length=3), seed)


def test_real_env_history_resets_across_an_episode_boundary():
    env = short_env()
    state, history = env.reset()
    assert state.shape == (25,) and history.shape == (75,)
    assert np.all(history[:50] == 0.0) and history[50] == 1.0  # ego present in o_0
    steps, out = 0, None
    while True:
        out = env.step(np.zeros(2, dtype=np.float32))
        steps += 1
        if steps == 1:  # h_1 = (0, o_0, o_1)
            assert np.all(out.history[:25] == 0.0) and out.history[25] == 1.0
        if out.terminated or out.truncated:
            break
    assert steps >= 3 and out.history[0] == 1.0, "late in the episode no slot is padding"
    _, history = env.reset()
    assert np.all(history[:50] == 0.0), "the new episode's history starts zero-padded"
    env.close()


def test_real_env_observation_is_the_occluded_noisy_state():
    env = short_env(seed=3, level="severe")
    state, history = env.reset()
    hidden, total = 0, 0
    for _ in range(60):
        out = env.step(np.zeros(2, dtype=np.float32))
        s, o = out.state.reshape(5, 5), out.history[-25:].reshape(5, 5)
        assert o[0, 0] == 1.0
        present = s[1:, 0] > 0.5
        rows_hidden = np.all(o[1:] == 0.0, axis=1)
        hidden += int((rows_hidden & present).sum())
        total += int(present.sum())
        visible = present & ~rows_hidden
        assert np.all(np.abs(o[1:][visible, 1:] - s[1:][visible, 1:]) < 0.6)
        if out.terminated or out.truncated:
            env.reset()
    assert 0.35 < hidden / total < 0.65  # severe: p = 0.5


def test_same_seed_gives_the_same_trajectory_with_occlusion_and_noise():
    def rollout(seed):
        env = short_env(seed=seed)
        rng = np.random.default_rng(99)
        frames = [np.concatenate(env.reset())]
        for _ in range(25):
            out = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            frames.append(np.concatenate([out.state, out.history, [out.reward]]))
            if out.terminated or out.truncated:
                frames.append(np.concatenate(env.reset()))
        env.close()
        return frames
    a, b, c = rollout(5), rollout(5), rollout(6)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_blackout_alternates_clear_and_blind_spells_of_the_configured_means(rng):
    """Episodes start clear; spells alternate with geometric lengths of the configured means;
    clear spells keep the level's occlusion and noise, blind spells have their own."""
    cfg = PomdpConfig(level="mild", occlusion_mode="blackout", mean_clear_steps=20.0,
                      mean_blind_steps=6.0, blind_occlusion_prob=0.9, blind_noise_std=0.1)
    model = ObservationModel(cfg, ROWS, rng)
    blind, occluded, residuals = [], {True: [], False: []}, {True: [], False: []}
    for episode in range(400):
        model.reset()
        first = True
        for _ in range(100):
            state = full_state(rng)
            obs = model.observe(state)
            if first:
                assert not model.blind, "an episode starts in a clear spell"
                first = False
            blind.append(model.blind)
            hidden = np.all(obs == 0.0, axis=1)
            occluded[model.blind].append(hidden[1:])
            visible = ~hidden
            residuals[model.blind].append((obs[visible, 1:] - state[visible, 1:]).ravel())
        blind.append(None)  # an episode boundary ends every spell
    flags = np.array([b is True for b in blind])
    clear = np.array([b is False for b in blind])
    blind_lengths, clear_lengths = burst_lengths(flags), burst_lengths(clear)
    # spells cut by the episode's end are shorter: the means sit a little under the configured
    assert np.mean(blind_lengths) == pytest.approx(6.0, rel=0.1)
    assert np.mean(clear_lengths) == pytest.approx(20.0 * (1 - 0.2), rel=0.15)
    assert np.mean(occluded[True]) == pytest.approx(0.9, abs=0.01)
    assert np.mean(occluded[False]) == pytest.approx(POMDP_LEVELS["mild"][1], abs=0.01)
    assert np.concatenate(residuals[True]).std() == pytest.approx(0.1, rel=0.05)
    assert np.concatenate(residuals[False]).std() == pytest.approx(POMDP_LEVELS["mild"][0],
                                                                   rel=0.03)


def test_blackout_spells_are_seeded_and_reported_per_step():
    cfg = PomdpConfig(level="mild", occlusion_mode="blackout", mean_clear_steps=5.0,
                      mean_blind_steps=3.0)
    env_cfg = EnvConfig(highway_config={"duration": 8})
    runs = []
    for _ in range(2):
        env = PomdpEnv(env_cfg, cfg, seed=3)
        env.reset(seed=11)
        runs.append([env.step(np.zeros(2, np.float32)).blind for _ in range(30)])
        env.close()
    assert runs[0] == runs[1] and any(runs[0]) and not all(runs[0])
    iid = PomdpEnv(env_cfg, PomdpConfig(level="mild"), seed=3)
    iid.reset(seed=11)
    assert not any(iid.step(np.zeros(2, np.float32)).blind for _ in range(10))
    iid.close()


def test_blind_spells_noise_widens_the_receivers_bound():
    from common.env.limits import NOISE_SIGMAS, observation_bound
    mild = PomdpConfig(level="mild")
    blackout = PomdpConfig(level="mild", occlusion_mode="blackout", blind_noise_std=0.1)
    assert observation_bound(EnvConfig(), mild) == 1 + NOISE_SIGMAS * 0.02
    assert observation_bound(EnvConfig(), blackout) == 1 + NOISE_SIGMAS * 0.1
