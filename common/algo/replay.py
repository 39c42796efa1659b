"""A fixed-capacity FIFO replay buffer of named numpy columns, sampled uniformly."""

from __future__ import annotations

import numpy as np


class ReplayBuffer:
    """Ring buffer; `columns` maps a name to its per-row shape (all float32).

    The columns share one (capacity, width) array, a row's columns side by side: a sampled
    row is then one run of memory instead of one scattered piece per column, which matters with
    the caches cold, as an update leaves them (`make bench`, section replay; docs/performance.md).
    """

    def __init__(self, capacity: int, columns: dict[str, tuple[int, ...]], seed: int):
        self.capacity = capacity
        self.spans: dict[str, tuple[slice, tuple[int, ...]]] = {}  # name -> (its fields, shape)
        width = 0
        for name, shape in columns.items():
            size = int(np.prod(shape, dtype=np.int64))
            self.spans[name] = (slice(width, width + size), shape)
            width += size
        self.rows = np.zeros((capacity, width), dtype=np.float32)
        # each column as a view of the rows, shaped (capacity, *shape)
        self.data = {name: self.rows[:, fields].reshape(capacity, *shape)
                     for name, (fields, shape) in self.spans.items()}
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
        return self.rows_at(self.rng.integers(0, self.size, size=batch_size))

    def sample_index(self, shape: tuple[int, ...]) -> np.ndarray:
        """Uniform row indices of any shape (e.g. one minibatch per ensemble member)."""
        return self.rng.integers(0, self.size, size=shape)

    def rows_at(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """The rows at `idx` (any shape), as contiguous columns shaped (*idx.shape, *shape)."""
        picked = self.rows[idx]  # one gather of whole rows
        return {name: np.ascontiguousarray(picked[..., fields]).reshape(*idx.shape, *shape)
                for name, (fields, shape) in self.spans.items()}

    def state_dict(self) -> dict:
        """The filled rows, the cursor and the sampler's generator state."""
        return {"data": {name: column[:self.size] for name, column in self.data.items()},
                "size": self.size, "cursor": self.cursor, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        for name, column in self.data.items():
            column[:state["size"]] = np.asarray(state["data"][name])
        self.size, self.cursor = state["size"], state["cursor"]
        self.rng.bit_generator.state = state["rng"]
