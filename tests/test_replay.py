"""The replay ring buffer."""

import numpy as np

from common.replay import ReplayBuffer


def test_fifo_overwrites_the_oldest_rows_and_samples_only_filled_ones():
    buf = ReplayBuffer(5, {"x": (2,), "r": ()}, seed=0)
    buf.add_batch({"x": np.arange(6).reshape(3, 2), "r": np.array([0, 1, 2])})
    assert buf.size == 3
    assert set(buf.sample(200)["r"].tolist()) == {0.0, 1.0, 2.0}
    buf.add_batch({"x": np.zeros((4, 2)), "r": np.array([3, 4, 5, 6])})
    assert buf.size == 5 and sorted(buf.data["r"].tolist()) == [2, 3, 4, 5, 6]
    buf.add({"x": [9, 9], "r": 7.0})
    assert sorted(buf.data["r"].tolist()) == [3, 4, 5, 6, 7]
    batch = buf.sample(8)
    assert batch["x"].shape == (8, 2) and batch["x"].dtype == np.float32


def test_a_batch_larger_than_the_buffer_keeps_its_newest_rows():
    buf = ReplayBuffer(3, {"r": ()}, seed=0)
    buf.add_batch({"r": np.arange(10)})
    assert buf.size == 3 and sorted(buf.data["r"].tolist()) == [7, 8, 9]


def test_extra_columns_are_ignored_and_sampling_is_seeded():
    a, b = (ReplayBuffer(10, {"r": ()}, seed=3) for _ in range(2))
    for buf in (a, b):
        buf.add_batch({"r": np.arange(10), "policy_version": np.arange(10)})
    assert np.array_equal(a.sample(5)["r"], b.sample(5)["r"])
    assert a.sample_index((4, 6)).shape == (4, 6)


def test_sampling_draws_only_filled_rows_though_unfilled_ones_hold_a_valid_reward():
    buf = ReplayBuffer(100, {"id": (), "reward": ()}, seed=0)
    buf.add_batch({"id": np.arange(1, 4), "reward": np.zeros(3)})  # reward 0, as in empty rows
    assert set(buf.sample(500)["id"].tolist()) == {1.0, 2.0, 3.0}
    idx = buf.sample_index((5, 100))
    assert idx.min() == 0 and idx.max() == 2
