"""How long a checkpoint of a full replay takes: the learner's state with a 50K-row replay
(the paper's buffer) written atomically and read back, as `train.checkpoint_every` does."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from common.config import preset
from common.run import builder, checkpoint


def measure(rows: int = 50_000) -> dict[str, float]:
    """Seconds to write and to read a bagsac learner checkpoint holding `rows` transitions."""
    cfg = preset("bagsac").validate()
    learner, replay = builder.make_learner(cfg), builder.make_replay(cfg)
    rng = np.random.default_rng(0)
    replay.add_batch({name: rng.normal(size=(rows, *column.shape[1:])).astype(np.float32)
                      for name, column in replay.data.items()})
    state = {"learner": learner.state_dict(), "replay": replay.state_dict(),
             "rng": checkpoint.global_rng_state()}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "learner-0.pt"
        write_s = checkpoint.save(path, state)
        size = path.stat().st_size
        start = time.perf_counter()
        checkpoint.load(path)
        read_s = time.perf_counter() - start
    return {"rows": rows, "megabytes": size / 2**20, "write_s": write_s, "read_s": read_s}


if __name__ == "__main__":
    print(measure())
