"""The forward-model ensemble of BA-GSAC: trained on its own replay of (h_t, a_t, target),
it scores incoming transitions with the pairwise disagreement u_t of paper Eq. 4.

Target `obs` is the next partial observation o_{t+1} (the paper); `state` is the next full
state s_{t+1} (the paper's proposed fix for observability blindness). Inputs and targets are
raw, as the paper specifies.
"""

from __future__ import annotations

import numpy as np
import torch

from common.algo import losses
from common.algo.networks import BatchedEnsemble
from common.algo.optim import FusedAdam
from common.algo.replay import ReplayBuffer
from common.config import RunConfig
from common.env.spec import dims


def forward_models(cfg: RunConfig, seed: int) -> BatchedEnsemble:
    """The N forward models f_i(h, a) -> target of a run; members differ only by their random
    init (paper Sec. 3.3.1), drawn from `seed`."""
    ens, widths = cfg.ensemble, dims(cfg)
    return BatchedEnsemble(ens.num_members, widths.history + widths.action, widths.state,
                           ens.hidden_size, ens.num_layers,
                           generator=torch.Generator().manual_seed(seed))


@torch.no_grad()
def disagreement(model: BatchedEnsemble, transitions: dict[str, np.ndarray]) -> np.ndarray:
    """u(h_t, a_t) of paper Eq. 4 under `model` for each row of a column batch, shape (B,)."""
    x = torch.from_numpy(np.concatenate([transitions["history"], transitions["action"]], axis=1))
    return losses.disagreement(model(x)).numpy()


class DisagreementEnsemble:
    """N forward models f_i(h, a) -> target, one batched module, and their replay."""

    def __init__(self, cfg: RunConfig, seed: int):
        ens = cfg.ensemble
        self.cfg = cfg
        widths = dims(cfg)
        self.state_dim = widths.state
        in_dim = widths.history + widths.action
        self.model = forward_models(cfg, seed)
        self.optimizer = FusedAdam(list(self.model.parameters()), lr=ens.lr)
        self.replay = ReplayBuffer(ens.buffer_size, {"input": (in_dim,), "target": (self.state_dim,)},
                                   seed)
        self.updates = 0
        self.steps = 0  # train_step calls, one per scored transition (for ensemble.train_start)

    def target(self, transitions: dict[str, np.ndarray]) -> np.ndarray:
        """The prediction target of each transition: o_{t+1} or s_{t+1}."""
        if self.cfg.ensemble.target == "state":
            return transitions["next_state"]
        return transitions["next_history"][:, -self.state_dim:]

    @staticmethod
    def inputs(transitions: dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([transitions["history"], transitions["action"]], axis=1)

    def disagreement(self, transitions: dict[str, np.ndarray]) -> np.ndarray:
        """u(h_t, a_t) under the current models for each transition of a column batch, (B,)."""
        return disagreement(self.model, transitions)

    def observe(self, transitions: dict[str, np.ndarray]) -> np.ndarray:
        """Score a batch with the current models, then add it to the ensemble's replay."""
        u = self.disagreement(transitions)
        self.replay.add_batch({"input": self.inputs(transitions), "target": self.target(transitions)})
        return u

    def state_dict(self) -> dict:
        """Models, optimiser, replay and counts (for a checkpoint)."""
        return {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "replay": self.replay.state_dict(), "updates": self.updates,
                "steps": self.steps}

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.replay.load_state_dict(state["replay"])
        self.updates = state["updates"]
        # older checkpoints: every run then trained from the first transition (train_start 0)
        self.steps = state.get("steps", self.updates)

    def train_step(self) -> float | None:
        """One Adam step, each member on its own uniform minibatch (drawn with replacement from
        whatever the replay holds, so by default training starts with the first transition, as
        in Algorithm 1); None for the first `ensemble.train_start` calls (one per scored
        transition) and while the replay is empty. The gradient of the summed members'
        MSE is written out (BatchedEnsemble.backward), as autograd would find it."""
        self.steps += 1
        if self.replay.size == 0 or self.steps <= self.cfg.ensemble.train_start:
            return None
        batch = self.replay.rows_at(
            self.replay.sample_index((self.model.members, self.cfg.ensemble.batch_size)))
        x, y = torch.from_numpy(batch["input"]), torch.from_numpy(batch["target"])
        with torch.no_grad():
            prediction, inputs = self.model.forward_with_inputs(x)
            loss = losses.ensemble_loss(prediction, y)
            # d/dprediction of sum_i mean_(B, D) (prediction_i - y_i)^2
            d_prediction = (prediction - y) * (2.0 / (y.shape[1] * y.shape[2]))
            self.optimizer.step(self.model.backward(inputs, d_prediction))
        self.updates += 1
        return loss.item() / self.model.members
