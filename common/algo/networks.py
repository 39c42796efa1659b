"""The networks of GSAC / BA-GSAC: squashed-Gaussian actors, twin critic, distillation net D,
and the batched forward-model ensemble."""

from __future__ import annotations

import math

import torch
from torch import nn

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


def mlp(in_dim: int, out_dim: int, hidden: int, layers: int) -> nn.Sequential:
    """`layers` hidden ReLU layers of width `hidden`, then a linear output.

    The ReLUs work in place on their linear layer's fresh output: the same values, one
    128 KB buffer (at batch 256) less to allocate and write per layer.
    """
    dims = [in_dim] + [hidden] * layers
    modules: list[nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:]):
        modules += [nn.Linear(a, b), nn.ReLU(inplace=True)]
    modules.append(nn.Linear(dims[-1], out_dim))
    return nn.Sequential(*modules)


class SquashedGaussianActor(nn.Module):
    """pi(a|x): tanh of a diagonal Gaussian, actions in [-1, 1]^A."""

    def __init__(self, in_dim: int, action_dim: int, hidden: int, layers: int):
        super().__init__()
        self.body = mlp(in_dim, 2 * action_dim, hidden, layers)
        self.action_dim = action_dim

    def _mean_log_std(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.body(x).chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Reparameterised sample a, its log-probability (B,), and the deterministic tanh(mean)."""
        mean, log_std = self._mean_log_std(x)
        std = log_std.exp()
        pre_tanh = mean + std * torch.randn_like(mean)
        action = torch.tanh(pre_tanh)
        gauss_logp = (-0.5 * ((pre_tanh - mean) / std) ** 2 - log_std
                      - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log|d tanh(u)/du| = 2 (log 2 - u - softplus(-2u)), numerically stable
        squash = (2.0 * (math.log(2.0) - pre_tanh - nn.functional.softplus(-2.0 * pre_tanh))).sum(-1)
        return action, gauss_logp - squash, torch.tanh(mean)

    def deterministic(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self._mean_log_std(x)[0])


class TwinCritic(nn.Module):
    """Q1(x, a), Q2(x, a) on the full state (guided methods) or on o_t (vanilla SAC)."""

    def __init__(self, in_dim: int, action_dim: int, hidden: int, layers: int):
        super().__init__()
        self.q1 = mlp(in_dim + action_dim, 1, hidden, layers)
        self.q2 = mlp(in_dim + action_dim, 1, hidden, layers)

    def forward(self, x: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        xa = torch.cat([x, action], dim=-1)
        return self.q1(xa).squeeze(-1), self.q2(xa).squeeze(-1)


class DistillationNet(nn.Module):
    """D(h) -> a: regresses the guiding actor's action from the observation history."""

    def __init__(self, in_dim: int, action_dim: int, hidden: int, layers: int):
        super().__init__()
        self.body = mlp(in_dim, action_dim, hidden, layers)

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.body(history))


class BatchedEnsemble(nn.Module):
    """N independent MLPs evaluated as one batched matmul per layer.

    Weights are (N, in, out); input (B, in) is broadcast to every member, input (N, B, in)
    gives each member its own minibatch. Output is (N, B, out).
    """

    def __init__(self, members: int, in_dim: int, out_dim: int, hidden: int, layers: int,
                 generator: torch.Generator | None = None):
        super().__init__()
        dims = [in_dim] + [hidden] * layers + [out_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for a, b in zip(dims[:-1], dims[1:]):
            bound = 1.0 / math.sqrt(a)  # nn.Linear's default init, per member
            w = torch.empty(members, a, b).uniform_(-bound, bound, generator=generator)
            bias = torch.empty(members, 1, b).uniform_(-bound, bound, generator=generator)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(bias))
        self.members = members

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_with_inputs(x)[0]

    def forward_with_inputs(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """The output and the input of each layer (for `backward`)."""
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.members, -1, -1)
        inputs = []
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            inputs.append(x)
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x, inputs

    def backward(self, inputs: list[torch.Tensor], d_out: torch.Tensor) -> list[torch.Tensor]:
        """Gradients of every parameter, in `parameters()` order (weights, then biases), for an
        upstream gradient d_out (N, B, out): per layer dW = x^T dy, db = sum_B dy, and dx = dy W^T
        masked where the ReLU that made x was off."""
        d_weights, d_biases = [], []
        dy = d_out
        for i in range(len(self.weights) - 1, -1, -1):
            d_weights.insert(0, torch.bmm(inputs[i].transpose(1, 2), dy))
            d_biases.insert(0, dy.sum(1, keepdim=True))
            if i > 0:
                dy = torch.ops.aten.threshold_backward(
                    torch.bmm(dy, self.weights[i].transpose(1, 2)), inputs[i], 0.0)
        return d_weights + d_biases
