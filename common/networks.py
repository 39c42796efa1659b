"""The networks of GSAC / BA-GSAC: squashed-Gaussian actors, twin critic, distillation net D,
and the batched forward-model ensemble."""

from __future__ import annotations

import math

import torch
from torch import nn

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


class _FusedMLPFunction(torch.autograd.Function):
    """Linear-ReLU-...-Linear as one autograd node, with the backward written out.

    Forward and backward run the very kernels autograd runs for the layer-by-layer graph
    (addmm; grad @ W, grad^T @ x, grad.sum(0), threshold_backward), on the same operands, so
    the results are bit-identical; what goes is the engine's bookkeeping of ~3 nodes a layer.
    Inputs: x, then (weight, bias) per layer; weights passed detached take no gradient.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, *params: torch.Tensor) -> torch.Tensor:
        layers = len(params) // 2
        inputs = [x]  # each layer's input; after the first, a ReLU's output
        h = x
        for i in range(layers):
            h = torch.addmm(params[2 * i + 1], h, params[2 * i].t())
            if i < layers - 1:
                h.relu_()
                inputs.append(h)
        ctx.save_for_backward(*inputs, *params[0::2])
        return h

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        saved = ctx.saved_tensors
        layers = len(saved) // 2
        inputs, weights = saved[:layers], saved[layers:]
        needs = ctx.needs_input_grad
        grads: list[torch.Tensor | None] = [None] * (1 + 2 * layers)
        for i in reversed(range(layers)):
            if needs[1 + 2 * i]:
                grads[1 + 2 * i] = grad.t().mm(inputs[i])
            if needs[2 + 2 * i]:
                grads[2 + 2 * i] = grad.sum(0)
            if i > 0:
                grad = torch.ops.aten.threshold_backward(grad.mm(weights[i]), inputs[i], 0)
            elif needs[0]:
                grads[0] = grad.mm(weights[0])
        return tuple(grads)


class MLP(nn.Sequential):
    """`layers` hidden ReLU layers of width `hidden`, then a linear output.

    With gradients on, the whole MLP is one autograd node (`_FusedMLPFunction`); `frozen=True`
    lets gradients reach the input but not the weights (an actor's loss through the critic).
    `fused = False` gives stock autograd's layer-by-layer graph (the reference update).
    """

    fused = True

    def __init__(self, in_dim: int, out_dim: int, hidden: int, layers: int):
        dims = [in_dim] + [hidden] * layers
        modules: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            modules += [nn.Linear(a, b), nn.ReLU(inplace=True)]
        modules.append(nn.Linear(dims[-1], out_dim))
        super().__init__(*modules)
        self.linears = [m for m in modules if isinstance(m, nn.Linear)]

    def forward(self, x: torch.Tensor, frozen: bool = False) -> torch.Tensor:
        if self.fused and torch.is_grad_enabled():
            params = [p.detach() if frozen else p for m in self.linears for p in (m.weight, m.bias)]
            return _FusedMLPFunction.apply(x, *params)
        if not frozen:
            return super().forward(x)
        for i, layer in enumerate(self.linears):
            x = nn.functional.linear(x, layer.weight.detach(), layer.bias.detach())
            x = x.relu_() if i < len(self.linears) - 1 else x
        return x


def mlp(in_dim: int, out_dim: int, hidden: int, layers: int) -> MLP:
    """`layers` hidden ReLU layers of width `hidden`, then a linear output."""
    return MLP(in_dim, out_dim, hidden, layers)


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

    def forward(self, x: torch.Tensor, action: torch.Tensor, frozen: bool = False
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Q1, Q2 (B,); `frozen`: gradients reach x and the action but not the weights."""
        xa = torch.cat([x, action], dim=-1)
        return self.q1(xa, frozen).squeeze(-1), self.q2(xa, frozen).squeeze(-1)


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
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.members, -1, -1)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x
