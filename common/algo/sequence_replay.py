"""The replay of a recurrent method: transitions in the order each env produced them, one ring
per env (a stream), sampled as subsequences of L consecutive steps of one stream.

A subsequence starts at a step drawn uniformly from every step that can start one, so each
stored step is as likely a start as any other. Its `mask` keeps the steps before the next
episode's first step (column `first`) and within what the stream holds; the columns of a
masked step are filler.
"""

from __future__ import annotations

import numpy as np

from common.algo.replay import ReplayBuffer


class SequenceReplay:
    """`streams` rings of capacity // streams rows each; `sample(n)` gives n // L
    subsequences as columns shaped (L, n // L, *shape) and their `mask` (L, n // L)."""

    def __init__(self, capacity: int, columns: dict[str, tuple[int, ...]], streams: int,
                 length: int, seed: int):
        if "first" not in columns:
            raise ValueError("a sequence replay needs the episode-start column `first`")
        self.streams = [ReplayBuffer(capacity // streams, columns, seed) for _ in range(streams)]
        self.length = length
        self.rng = np.random.default_rng(seed)

    @property
    def size(self) -> int:
        return sum(s.size for s in self.streams)

    def add_batch(self, batch: dict[str, np.ndarray], stream: np.ndarray | int = 0) -> None:
        """Append rows, in order, to the ring of their stream (one id, or one per row)."""
        n = len(next(iter(batch.values())))
        ids = np.broadcast_to(np.asarray(stream), (n,))
        for s in np.unique(ids):
            rows = ids == s
            self.streams[int(s)].add_batch({k: v[rows] for k, v in batch.items()})

    def add(self, row: dict[str, np.ndarray | float], stream: int = 0) -> None:
        """Append one row to `stream`."""
        self.add_batch({k: np.asarray(v, dtype=np.float32)[None] for k, v in row.items()}, stream)

    def start_counts(self) -> np.ndarray:
        """How many steps of each stream can start a subsequence (all but the last L - 1, and
        one for a stream shorter than L)."""
        return np.array([max(s.size - self.length + 1, 1) if s.size else 0 for s in self.streams])

    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        """batch_size // L subsequences, each within one stream, and their mask."""
        L, n = self.length, batch_size // self.length
        counts = self.start_counts()
        which = self.rng.choice(len(self.streams), size=n, p=counts / counts.sum())
        start = self.rng.integers(0, counts[which])
        positions = start[None, :] + np.arange(L)[:, None]  # (L, n), 0 = a stream's oldest row
        sizes = np.array([s.size for s in self.streams])[which]
        out: dict[str, np.ndarray] = {}
        for s in np.unique(which):
            cols = which == s
            ring = self.streams[int(s)]
            oldest = (ring.cursor - ring.size) % ring.capacity
            held = np.minimum(positions[:, cols], ring.size - 1)
            for name, column in ring.rows_at((oldest + held) % ring.capacity).items():
                if name not in out:
                    out[name] = np.empty((L, n, *column.shape[2:]), dtype=np.float32)
                out[name][:, cols] = column
        # a step is kept while no later step of its subsequence starts an episode
        later_episode = np.cumsum(out["first"][1:] > 0.5, axis=0) > 0
        later_episode = np.concatenate([np.zeros((1, n), dtype=bool), later_episode])
        out["mask"] = ((positions < sizes[None, :]) & ~later_episode).astype(np.float32)
        return out

    def state_dict(self) -> dict:
        """Every stream's rows and cursor, and the sampler's generator state."""
        return {"streams": [s.state_dict() for s in self.streams],
                "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        for ring, saved in zip(self.streams, state["streams"]):
            ring.load_state_dict(saved)
        self.rng.bit_generator.state = state["rng"]
