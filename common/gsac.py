"""The GSAC learner: twin critic, guiding actor, control actor, distillation net D and the two
entropy temperatures, updated in the order of paper Algorithm 1.

Vanilla SAC (`sac.guided = False`) keeps only the control actor and puts the critic on o_t: the
replay then has no state columns at all, so privileged input cannot reach it.
"""

from __future__ import annotations

import copy
from contextlib import contextmanager
from typing import Iterator

import numpy as np
import torch
from torch import nn

from common import losses
from common.config import ACTION_DIM, RunConfig
from common.networks import DistillationNet, SquashedGaussianActor, TwinCritic


def transition_columns(cfg: RunConfig) -> dict[str, tuple[int, ...]]:
    """The replay columns of a method; state columns only where the method is guided."""
    s, h = cfg.env.state_dim, cfg.history_dim
    columns: dict[str, tuple[int, ...]] = {
        "history": (h,), "action": (ACTION_DIM,), "reward": (), "terminal": (),
        "next_history": (h,),
    }
    if cfg.sac.guided:
        columns.update({"state": (s,), "next_state": (s,)})
    return columns


@contextmanager
def frozen(module: nn.Module) -> Iterator[None]:
    """Let gradients flow through `module` to its inputs without computing its own."""
    params = list(module.parameters())
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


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


class GSACLearner:
    """Owns the trainable networks and optimisers; `update(batch, lambda_t)` is one step."""

    def __init__(self, cfg: RunConfig):
        sac = cfg.sac
        self.cfg = cfg
        self.guided = sac.guided
        s_dim, h_dim = cfg.env.state_dim, cfg.history_dim
        net = dict(hidden=sac.hidden_size, layers=sac.num_layers)
        critic_in = s_dim if self.guided else h_dim

        self.control = SquashedGaussianActor(h_dim, ACTION_DIM, **net)
        self.critic = TwinCritic(critic_in, ACTION_DIM, **net)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.control_temp = Temperature(sac.init_alpha, -float(ACTION_DIM))
        modules: dict[str, nn.Module] = {"control": self.control, "critic": self.critic,
                                         "control_temp": self.control_temp}
        if self.guided:
            self.guiding = SquashedGaussianActor(s_dim, ACTION_DIM, **net)
            self.distill = DistillationNet(h_dim, ACTION_DIM, **net)
            self.guiding_temp = Temperature(sac.init_alpha, -float(ACTION_DIM))
            modules.update(guiding=self.guiding, distill=self.distill,
                           guiding_temp=self.guiding_temp)
        self.optimizers = {name: torch.optim.Adam(m.parameters(), lr=sac.lr, fused=True)
                           for name, m in modules.items()}
        self.updates = 0

    @staticmethod
    def _step(optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> None:
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    def update(self, batch: dict[str, torch.Tensor], lam: float) -> dict[str, float]:
        """One gradient step on every network, then the Polyak target update."""
        opt, gamma = self.optimizers, self.cfg.sac.gamma
        history, action = batch["history"], batch["action"]
        if self.guided:
            critic_x, next_critic_x = batch["state"], batch["next_state"]
            target_actor, target_alpha = self.guiding, self.guiding_temp.alpha
            next_actor_x = batch["next_state"]
        else:
            critic_x, next_critic_x = history, batch["next_history"]
            target_actor, target_alpha = self.control, self.control_temp.alpha
            next_actor_x = batch["next_history"]

        # Critic: TD target from pi_g on s' (vanilla SAC: pi_c on o').
        with torch.no_grad():
            next_action, next_logp, _ = target_actor(next_actor_x)
            next_q1, next_q2 = self.critic_target(next_critic_x, next_action)
            target = losses.td_target(batch["reward"], batch["terminal"], next_q1, next_q2,
                                      next_logp, target_alpha, gamma)
        q1, q2 = self.critic(critic_x, action)
        critic_loss = losses.critic_loss(q1, q2, target)
        self._step(opt["critic"], critic_loss)
        metrics = {"critic_loss": critic_loss.item(), "q_mean": q1.mean().item()}

        with frozen(self.critic):
            if self.guided:
                # Guiding actor: max-entropy objective on the full state (Eq. 2).
                g_action, g_logp, _ = self.guiding(batch["state"])
                g_q = torch.min(*self.critic(critic_x, g_action))
                guiding_loss = losses.max_entropy_actor_loss(g_q, g_logp, self.guiding_temp.alpha)
                self._step(opt["guiding"], guiding_loss)
                self._step(opt["guiding_temp"], self.guiding_temp.loss(g_logp))
                metrics.update(guiding_loss=guiding_loss.item(),
                               alpha_guiding=self.guiding_temp.alpha.item())

            # Control actor on h_t, with the lambda-weighted distillation term (Eq. 3 / 6).
            c_action, c_logp, c_mean = self.control(history)
            c_q = torch.min(*self.critic(critic_x, c_action))
            alpha_c = self.control_temp.alpha
            if self.guided:
                distilled = self.distill(history)
                control_loss = losses.control_actor_loss(c_q, c_logp, alpha_c, c_mean, distilled, lam)
                metrics["distill_gap"] = losses.distillation_penalty(c_mean, distilled).item()
            else:
                control_loss = losses.max_entropy_actor_loss(c_q, c_logp, alpha_c)
            self._step(opt["control"], control_loss)
        self._step(opt["control_temp"], self.control_temp.loss(c_logp))
        metrics.update(control_loss=control_loss.item(), alpha_control=self.control_temp.alpha.item(),
                       control_entropy=-c_logp.mean().item())

        if self.guided:
            # D: supervised regression of pi_g's deterministic action from h_t.
            with torch.no_grad():
                teacher = self.guiding.deterministic(batch["state"])
            distill_loss = losses.distillation_loss(distilled, teacher)
            self._step(opt["distill"], distill_loss)
            metrics["distill_loss"] = distill_loss.item()

        losses.polyak_update(self.critic_target, self.critic, self.cfg.sac.tau)
        self.updates += 1
        return metrics

    def policy_modules(self) -> dict[str, nn.Module]:
        """The networks an actor process needs to act."""
        if self.guided:
            return {"control": self.control, "guiding": self.guiding}
        return {"control": self.control}


def to_tensors(batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """Zero-copy view of a numpy minibatch as float32 tensors."""
    return {k: torch.from_numpy(v) for k, v in batch.items()}
