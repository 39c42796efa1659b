"""The replay ring buffer."""

import numpy as np

from common.algo.replay import ReplayBuffer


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


def test_a_sampled_row_keeps_its_columns_together_and_each_comes_out_contiguous():
    buf = ReplayBuffer(50, {"x": (2,), "r": (), "grid": (2, 3)}, seed=0)
    ids = np.arange(40, dtype=np.float32)
    buf.add_batch({"x": np.stack([ids, -ids], 1), "r": ids * 10,
                   "grid": ids[:, None, None] + np.arange(6).reshape(1, 2, 3) / 10})
    batch = buf.sample(300)
    assert np.array_equal(batch["x"][:, 0], batch["r"] / 10)
    assert np.array_equal(batch["x"][:, 1], -batch["x"][:, 0])
    assert np.allclose(batch["grid"] - batch["x"][:, :1, None], np.arange(6).reshape(2, 3) / 10,
                       atol=1e-4)
    assert all(column.flags.c_contiguous for column in batch.values())
    idx = buf.sample_index((4, 7))
    members = buf.rows_at(idx)
    assert members["grid"].shape == (4, 7, 2, 3) and members["r"].shape == (4, 7)
    for name, column in buf.data.items():
        assert np.array_equal(members[name], column[idx])
