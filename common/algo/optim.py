"""The optimiser of every network of a run: Adam on fixed parameter lists, fused."""

from __future__ import annotations

import torch
from torch import nn


class FusedAdam:
    """Adam with PyTorch's defaults over a fixed list of parameters, stepped with given gradients.

    Runs the kernel of torch.optim.Adam(fused=True), `torch._fused_adam_`, on the same state
    (float32 step counts, zero moments), so the updates are bit-identical, without that class's
    per-step Python bookkeeping, `.grad` fields or `zero_grad`.
    """

    def __init__(self, params: list[nn.Parameter], lr: float,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        self.params = params
        self.lr, self.betas, self.eps = lr, betas, eps
        self.exp_avgs = [torch.zeros_like(p) for p in params]
        self.exp_avg_sqs = [torch.zeros_like(p) for p in params]
        # torch.optim.Adam keeps a step count per parameter; here they always agree, so one
        # count, passed for every parameter, is one increment per step instead of one each
        self.step_count = torch.zeros((), dtype=torch.float32)

    def minimise(self, loss: torch.Tensor) -> None:
        """One Adam step on d loss / d params."""
        # contiguous, as .backward() would store them: the kernel's rounding depends on it
        self.step([g.contiguous() for g in torch.autograd.grad(loss, self.params)])

    def step(self, grads: list[torch.Tensor]) -> None:
        """One Adam step with the given gradients, one per parameter, in order."""
        self.step_count += 1
        torch._fused_adam_(self.params, grads, self.exp_avgs, self.exp_avg_sqs, [],
                           [self.step_count] * len(self.params),
                           amsgrad=False, lr=self.lr, beta1=self.betas[0], beta2=self.betas[1],
                           weight_decay=0.0, eps=self.eps, maximize=False, grad_scale=None,
                           found_inf=None)

    def state_dict(self) -> dict[str, list[torch.Tensor]]:
        return {"exp_avgs": self.exp_avgs, "exp_avg_sqs": self.exp_avg_sqs,
                "steps": [self.step_count] * len(self.params)}

    def load_state_dict(self, state: dict[str, list[torch.Tensor]]) -> None:
        for name in ("exp_avgs", "exp_avg_sqs"):
            for mine, saved in zip(getattr(self, name), state[name], strict=True):
                mine.copy_(saved)
        steps = state["steps"]
        if len(steps) != len(self.params) or any(not torch.equal(s, steps[0]) for s in steps):
            raise ValueError(f"optimiser state: {len(steps)} step counts, not "
                             f"{len(self.params)} equal ones")
        self.step_count.copy_(steps[0])
