"""A fixed-capacity FIFO replay buffer of named numpy columns, sampled uniformly."""

from __future__ import annotations

import numpy as np


class ReplayBuffer:
    """Ring buffer; `columns` maps a name to its per-row shape (all float32)."""

    def __init__(self, capacity: int, columns: dict[str, tuple[int, ...]], seed: int):
        self.capacity = capacity
        self.data = {name: np.zeros((capacity, *shape), dtype=np.float32)
                     for name, shape in columns.items()}
        self.rng = np.random.default_rng(seed)
        self.size = 0
        self.cursor = 0

    def add_batch(self, batch: dict[str, np.ndarray]) -> None:
        """Insert rows; every column of the buffer must be present with a leading batch axis."""
        n = len(next(iter(batch.values())))
        if n > self.capacity:
            batch = {k: v[-self.capacity:] for k, v in batch.items()}
            n = self.capacity
        idx = (self.cursor + np.arange(n)) % self.capacity
        for name, column in self.data.items():
            column[idx] = batch[name]
        self.cursor = int((self.cursor + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def add(self, row: dict[str, np.ndarray | float]) -> None:
        """Insert one row."""
        self.add_batch({k: np.asarray(v, dtype=np.float32)[None] for k, v in row.items()})

    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        """Uniform sample with replacement."""
        idx = self.rng.integers(0, self.size, size=batch_size)
        return {name: column[idx] for name, column in self.data.items()}

    def sample_index(self, shape: tuple[int, ...]) -> np.ndarray:
        """Uniform row indices of any shape (e.g. one minibatch per ensemble member)."""
        return self.rng.integers(0, self.size, size=shape)

    def state_dict(self) -> dict:
        """The filled rows, the cursor and the sampler's generator state."""
        return {"data": {name: column[:self.size] for name, column in self.data.items()},
                "size": self.size, "cursor": self.cursor, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        for name, column in self.data.items():
            column[:state["size"]] = np.asarray(state["data"][name])
        self.size, self.cursor = state["size"], state["cursor"]
        self.rng.bit_generator.state = state["rng"]
