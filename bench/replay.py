"""How long a learner's minibatch takes to come out of a full replay (the paper's 50K rows of
bagsac's columns), from common.algo.replay's one array of whole rows against one array per column
(the plain layout), with the caches evicted before each draw, as an update evicts them
in training. Both draw the same rows."""

from __future__ import annotations

import statistics
import time

import numpy as np

from common.algo.gsac import to_tensors
from common.config import preset
from common.run import builder

EVICT_BYTES = 64 * 2**20  # more than this machine's caches


def measure(rows: int = 50_000, batch: int = 256, draws: int = 300) -> dict[str, float]:
    """Microseconds per minibatch (sampling and the tensor views) of each layout; medians."""
    cfg = preset("bagsac").validate()
    replay = builder.make_replay(cfg)
    rng = np.random.default_rng(0)
    replay.add_batch({name: rng.normal(size=(rows, *column.shape[1:])).astype(np.float32)
                      for name, column in replay.data.items()})
    per_column = {name: column.copy() for name, column in replay.data.items()}
    evict = np.ones(EVICT_BYTES // 4, dtype=np.float32)
    layouts = {
        "row_store": replay.rows_at,
        "column_arrays": lambda idx: {name: column[idx] for name, column in per_column.items()},
    }
    times: dict[str, list[float]] = {name: [] for name in layouts}
    for _ in range(draws):
        idx = replay.sample_index((batch,))
        for name, draw in layouts.items():
            evict += 1.0
            start = time.perf_counter()
            to_tensors(draw(idx))
            times[name].append(1e6 * (time.perf_counter() - start))
    result = {f"{name}_us": statistics.median(values) for name, values in times.items()}
    result.update(rows=rows, batch=batch,
                  speedup=result["column_arrays_us"] / result["row_store_us"])
    return result


if __name__ == "__main__":
    print(measure())
