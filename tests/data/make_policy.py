"""Train the small control actor that tests/test_fastsim.py drives envs with, and save it.

    .venv/bin/python -m tests.data.make_policy

A 600-step serial run of the `fixed` preset (history of 3 observations, as every preset the test
uses) on highway-fast-v0, with the test suite's small networks; writes tests/data/policy.pt: the
control actor's state dict and its shape.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import torch

from common.env.spec import dims
from services.serial.trainer import SerialTrainer
from tests.conftest import small_config

OUT = Path(__file__).with_name("policy.pt")


def main() -> None:
    with tempfile.TemporaryDirectory() as runs:
        cfg = small_config("fixed", Path(runs), steps=600)
        trainer = SerialTrainer(cfg, quiet=True)
        trainer.run()
    actor = trainer.learner.policy_modules()["control"]
    torch.save({"in_dim": dims(cfg).history, "hidden": cfg.sac.hidden_size,
                "layers": cfg.sac.num_layers, "state_dict": actor.state_dict()}, OUT)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
