"""The GSAC learner: twin critic, guiding actor, control actor, distillation net D and the two
entropy temperatures, updated in the order of paper Algorithm 1. `GSACLearner.update` is the
specification of the update: the faster paths (common/algo/manual_gsac.py, `sac.update=manual`
and `compiled`) compute the same gradients by hand and are tested against it.

Vanilla SAC (`sac.guided = False`) keeps only the control actor and puts the critic on o_t: the
replay then has no state columns at all, so privileged input cannot reach it.

An update is three gradient steps: the critic; then, against the updated critic, the guiding
actor, the control actor and both temperatures at once (their losses touch disjoint parameters,
so one gradient of their sum is each one's own gradient); then D onto the updated guiding
actor. It computes exactly what one optimiser step per loss would (bench/reference_gsac.py,
checked bit for bit by tests/test_fast_update.py), with fewer calls, and its metrics stay
tensors until they are read.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator, Mapping

import numpy as np
import torch
from torch import nn

from common.algo import losses
from common.algo.networks import DistillationNet, SquashedGaussianActor, TwinCritic
from common.algo.optim import FusedAdam
from common.config import RunConfig
from common.env.spec import dims

Batch = dict[str, torch.Tensor]


class Temperature(nn.Module):
    """alpha = exp(log_alpha), tuned towards a target entropy of -|A|."""

    def __init__(self, init_alpha: float, target_entropy: float):
        super().__init__()
        self.log_alpha = nn.Parameter(torch.tensor(float(np.log(init_alpha))))
        self.target_entropy = target_entropy

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp().detach()

    def loss(self, logp: torch.Tensor) -> torch.Tensor:
        return losses.temperature_loss(self.log_alpha, logp, self.target_entropy)


# The metrics of an update (vanilla SAC: no guiding_*, distill_*, alpha_guiding), in logged order.
METRICS = ("critic_loss", "q_mean", "guiding_loss", "alpha_guiding", "distill_gap", "control_loss",
           "alpha_control", "control_entropy", "distill_loss")


class UpdateMetrics(Mapping[str, float]):
    """One update's metrics, held as 0-d tensors: floats (one `tolist`) only once they are read."""

    def __init__(self, tensors: dict[str, torch.Tensor]):
        self._tensors = tensors
        self._floats: dict[str, float] | None = None

    def _values(self) -> dict[str, float]:
        if self._floats is None:
            values = torch.stack(list(self._tensors.values())).tolist()
            self._floats = dict(zip(self._tensors, values))
        return self._floats

    def __getitem__(self, key: str) -> float:
        return self._values()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._tensors)

    def __len__(self) -> int:
        return len(self._tensors)


class LearnerState:
    """A learner's checkpoint: its `modules()`, `optimizers` and update count."""

    optimizers: dict[str, FusedAdam]
    updates: int

    def modules(self) -> dict[str, nn.Module]:
        raise NotImplementedError

    def state_dict(self) -> dict:
        """Networks, targets, temperatures, optimiser moments and the update count."""
        return {"modules": {name: m.state_dict() for name, m in self.modules().items()},
                "optimizers": {name: o.state_dict() for name, o in self.optimizers.items()},
                "updates": self.updates}

    def load_state_dict(self, state: dict) -> None:
        for name, module in self.modules().items():
            module.load_state_dict(state["modules"][name])
        for name, optimizer in self.optimizers.items():
            optimizer.load_state_dict(state["optimizers"][name])
        self.updates = state["updates"]


class GSACLearner(LearnerState):
    """Owns the trainable networks and optimisers; `update(batch, lambda)` is one step."""

    def __init__(self, cfg: RunConfig):
        sac = cfg.sac
        self.cfg = cfg
        self.guided = sac.guided
        widths = dims(cfg)
        s_dim, h_dim, a_dim = widths.state, widths.history, widths.action
        net = dict(hidden=sac.hidden_size, layers=sac.num_layers)
        critic_in = s_dim if self.guided else h_dim

        self.control = SquashedGaussianActor(h_dim, a_dim, **net)
        self.critic = TwinCritic(critic_in, a_dim, **net)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.control_temp = Temperature(sac.init_alpha, -float(a_dim))
        # The actor losses of one update touch disjoint parameters: one optimiser steps them all.
        actors: list[nn.Module] = [self.control, self.control_temp]
        if self.guided:
            self.guiding = SquashedGaussianActor(s_dim, a_dim, **net)
            self.distill = DistillationNet(h_dim, a_dim, **net)
            self.guiding_temp = Temperature(sac.init_alpha, -float(a_dim))
            actors += [self.guiding, self.guiding_temp]
        groups = {"critic": [self.critic], "actors": actors}
        if self.guided:
            groups["distill"] = [self.distill]
        self.optimizers = {name: FusedAdam([p for m in ms for p in m.parameters()], sac.lr)
                           for name, ms in groups.items()}
        self.updates = 0

    def modules(self) -> dict[str, nn.Module]:
        """Every network and temperature of the learner, the critic's target included."""
        return {name: m for name, m in vars(self).items() if isinstance(m, nn.Module)}

    def update(self, batch: Batch, lam: float | torch.Tensor) -> UpdateMetrics:
        """One gradient step on every network, in the order of paper Algorithm 1, then the
        Polyak target update; `lam` is lambda_t, or one lambda_i per row (a (B,) tensor)."""
        opt = self.optimizers
        critic_loss, metrics = self._critic_loss(batch)
        opt["critic"].minimise(critic_loss)
        # D(h_t) before its step: detached in the control loss, regressed onto pi_g below.
        distilled = self.distill(batch["history"]) if self.guided else None
        actor_loss, actor_metrics = self._actor_loss(batch, lam, distilled)
        opt["actors"].minimise(actor_loss)
        metrics.update(actor_metrics)
        metrics["alpha_control"] = self.control_temp.alpha  # after their step
        if self.guided:
            metrics["alpha_guiding"] = self.guiding_temp.alpha
            distill_loss = self._distill_loss(batch, distilled)
            opt["distill"].minimise(distill_loss)
            metrics["distill_loss"] = distill_loss.detach()
        losses.polyak_update(self.critic_target, self.critic, self.cfg.sac.tau)
        self.updates += 1
        return UpdateMetrics({k: metrics[k] for k in METRICS if k in metrics})

    def _critic_x(self, batch: Batch, prefix: str = "") -> torch.Tensor:
        """The critic's input: the state for guided methods, o_t for vanilla SAC."""
        return batch[prefix + ("state" if self.guided else "history")]

    def _critic_loss(self, batch: Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Twin-critic regression onto the TD target from pi_g on s' (vanilla SAC: pi_c on o')."""
        target_actor, target_temp = ((self.guiding, self.guiding_temp) if self.guided
                                     else (self.control, self.control_temp))
        next_x = self._critic_x(batch, "next_")
        with torch.no_grad():
            next_action, next_logp, _ = target_actor(next_x)
            next_q1, next_q2 = self.critic_target(next_x, next_action)
            target = losses.td_target(batch["reward"], batch["terminal"], next_q1, next_q2,
                                      next_logp, target_temp.alpha, self.cfg.sac.gamma)
        q1, q2 = self.critic(self._critic_x(batch), batch["action"])
        loss = losses.critic_loss(q1, q2, target)
        return loss, {"critic_loss": loss.detach(), "q_mean": q1.detach().mean()}

    def _actor_loss(self, batch: Batch, lam: float | torch.Tensor, distilled: torch.Tensor | None
                    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The sum of the actor and temperature losses against the updated critic.

        They touch disjoint parameters (alpha, log pi and D are detached where they meet), so the
        gradient of the sum w.r.t. the actor parameters is each one's own gradient, and the
        critic, whose parameters are not among them, gets none.
        """
        critic_x = self._critic_x(batch)
        metrics: dict[str, torch.Tensor] = {}
        terms: list[torch.Tensor] = []
        if self.guided:
            # Guiding actor: max-entropy objective on the full state (Eq. 2).
            g_action, g_logp, _ = self.guiding(batch["state"])
            g_q = torch.min(*self.critic(critic_x, g_action))
            guiding_loss = losses.max_entropy_actor_loss(g_q, g_logp, self.guiding_temp.alpha)
            terms += [guiding_loss, self.guiding_temp.loss(g_logp)]
            metrics["guiding_loss"] = guiding_loss.detach()

        # Control actor on h_t, with the lambda-weighted distillation term (Eq. 3 / 6).
        c_action, c_logp, c_mean = self.control(batch["history"])
        c_q = torch.min(*self.critic(critic_x, c_action))
        alpha_c = self.control_temp.alpha
        if self.guided:
            control_loss = losses.control_actor_loss(c_q, c_logp, alpha_c, c_mean, distilled, lam)
            with torch.no_grad():
                metrics["distill_gap"] = losses.distillation_penalty(c_mean, distilled)
        else:
            control_loss = losses.max_entropy_actor_loss(c_q, c_logp, alpha_c)
        terms += [control_loss, self.control_temp.loss(c_logp)]
        metrics.update(control_loss=control_loss.detach(), control_entropy=-c_logp.detach().mean())
        return sum(terms), metrics

    def _distill_loss(self, batch: Batch, distilled: torch.Tensor) -> torch.Tensor:
        """D: supervised regression of the updated pi_g's deterministic action from h_t."""
        with torch.no_grad():
            teacher = self.guiding.deterministic(batch["state"])
        return losses.distillation_loss(distilled, teacher)

    def policy_modules(self) -> dict[str, nn.Module]:
        """The networks an actor process needs to act."""
        if self.guided:
            return {"control": self.control, "guiding": self.guiding}
        return {"control": self.control}


def to_tensors(batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """Zero-copy view of a numpy minibatch as float32 tensors."""
    return {k: torch.from_numpy(v) for k, v in batch.items()}
