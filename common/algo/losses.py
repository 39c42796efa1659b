"""The update rules of GSAC / BA-GSAC as small pure functions on tensors.

Every function returns a scalar loss to minimise (or a target); nothing here owns state.
"""

from __future__ import annotations

import torch
from torch import nn


def td_target(reward: torch.Tensor, terminal: torch.Tensor, next_q1: torch.Tensor,
              next_q2: torch.Tensor, next_logp: torch.Tensor, alpha: torch.Tensor | float,
              gamma: float) -> torch.Tensor:
    """y = r + gamma (1 - done) (min_i Q'_i(s', a') - alpha log pi(a'|s')), a' ~ pi(.|s')."""
    soft_value = torch.min(next_q1, next_q2) - alpha * next_logp
    return (reward + gamma * (1.0 - terminal) * soft_value).detach()


def critic_loss(q1: torch.Tensor, q2: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Twin-critic regression onto the (detached) TD target."""
    return ((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean()


def max_entropy_actor_loss(q: torch.Tensor, logp: torch.Tensor,
                           alpha: torch.Tensor | float) -> torch.Tensor:
    """-J of paper Eq. 2: E[alpha log pi(a|x) - Q(s, a)], a reparameterised."""
    return (alpha * logp - q).mean()


def distillation_gaps(control_action: torch.Tensor, distilled_action: torch.Tensor) -> torch.Tensor:
    """|| pi_c(h_i) - D(h_i) ||^2 of each row, D detached: the term only moves the control actor."""
    return ((control_action - distilled_action.detach()) ** 2).sum(-1)


def distillation_penalty(control_action: torch.Tensor, distilled_action: torch.Tensor) -> torch.Tensor:
    """E || pi_c(h) - D(h) ||^2 with D detached."""
    return distillation_gaps(control_action, distilled_action).mean()


def weighted_distillation_penalty(control_action: torch.Tensor, distilled_action: torch.Tensor,
                                  lam: torch.Tensor | float) -> torch.Tensor:
    """lambda_t E ||pi_c(h) - D(h)||^2 for one lambda_t; for one lambda_i per row (a (B,)
    tensor), E[lambda_i ||pi_c(h_i) - D(h_i)||^2]. D detached."""
    if isinstance(lam, torch.Tensor) and lam.ndim == 1:
        return (lam * distillation_gaps(control_action, distilled_action)).mean()
    return lam * distillation_penalty(control_action, distilled_action)


def control_actor_loss(q: torch.Tensor, logp: torch.Tensor, alpha: torch.Tensor | float,
                       control_action: torch.Tensor, distilled_action: torch.Tensor,
                       lam: torch.Tensor | float) -> torch.Tensor:
    """-J_c of paper Eq. 3 / Eq. 6: the max-entropy loss plus lambda_t ||pi_c(h) - D(h)||^2
    (lambda_t one number, or one per row: weighted_distillation_penalty)."""
    return (max_entropy_actor_loss(q, logp, alpha)
            + weighted_distillation_penalty(control_action, distilled_action, lam))


def distillation_loss(distilled_action: torch.Tensor, guiding_action: torch.Tensor) -> torch.Tensor:
    """D's supervised loss: regress the guiding actor's (detached) action from h."""
    return ((distilled_action - guiding_action.detach()) ** 2).sum(-1).mean()


def temperature_loss(log_alpha: torch.Tensor, logp: torch.Tensor,
                     target_entropy: float) -> torch.Tensor:
    """Automatic entropy tuning: drive E[-log pi] towards the target entropy (-|A|)."""
    return -(log_alpha * (logp.detach() + target_entropy)).mean()


def ensemble_loss(predictions: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Sum over members of each member's MSE, so every member learns at the same rate."""
    return ((predictions - targets) ** 2).mean(dim=(1, 2)).sum()


def disagreement(predictions: torch.Tensor) -> torch.Tensor:
    """Paper Eq. 4: u = 2 / (N (N - 1)) sum_{i<j} ||y_i - y_j||^2, per input; (N, B, D) -> (B,).

    Uses sum_{i<j} ||y_i - y_j||^2 = N sum_i ||y_i - mean||^2. One member gives u = 0.
    """
    n = predictions.shape[0]
    if n < 2:
        return torch.zeros(predictions.shape[1], dtype=predictions.dtype)
    centred = predictions - predictions.mean(dim=0, keepdim=True)
    pair_sum = n * (centred ** 2).sum(dim=(0, 2))
    return 2.0 * pair_sum / (n * (n - 1))


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """theta' <- (1 - tau) theta' + tau theta."""
    target_params = list(target.parameters())
    torch._foreach_lerp_(target_params, list(source.parameters()), tau)
