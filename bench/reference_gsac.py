"""The GSAC learner written plainly: one optimiser and one backward per loss, a `.item()` per
metric, out-of-place ReLUs, in the order of paper Algorithm 1. Kept as the readable reference
that the equivalence test (tests/test_fast_update.py) and the benchmark (bench/update.py) hold
the fast `common.algo.gsac.GSACLearner` to.
"""

from __future__ import annotations

import copy
from contextlib import contextmanager
from typing import Iterator

import torch
from torch import nn

from common.algo import losses
from common.algo.gsac import Temperature
from common.algo.networks import DistillationNet, SquashedGaussianActor, TwinCritic
from common.config import RunConfig
from common.env.spec import dims


def out_of_place_relus(module: nn.Module) -> None:
    """Give `module` the out-of-place ReLUs the networks first had (same values)."""
    for m in module.modules():
        if isinstance(m, nn.ReLU):
            m.inplace = False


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


class ReferenceGSACLearner:
    """Owns the trainable networks and optimisers; `update(batch, lambda_t)` is one step.

    Built from the same seed as GSACLearner it draws the same initial weights.
    """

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
        modules: dict[str, nn.Module] = {"control": self.control, "critic": self.critic,
                                         "control_temp": self.control_temp}
        if self.guided:
            self.guiding = SquashedGaussianActor(s_dim, a_dim, **net)
            self.distill = DistillationNet(h_dim, a_dim, **net)
            self.guiding_temp = Temperature(sac.init_alpha, -float(a_dim))
            modules.update(guiding=self.guiding, distill=self.distill,
                           guiding_temp=self.guiding_temp)
        self.optimizers = {name: torch.optim.Adam(m.parameters(), lr=sac.lr, fused=True)
                           for name, m in modules.items()}
        for m in (*modules.values(), self.critic_target):
            out_of_place_relus(m)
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
