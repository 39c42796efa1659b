"""The GSAC update of common.algo.gsac with its gradients written out by hand: no autograd graph.

The same three steps, in the same order, on the same noise (three `randn(B, A)` draws: pi_g on
s', then pi_g on s, then pi_c on h, as the autograd update draws them), with the losses' forward
values from common.algo.losses. What autograd would find by walking a graph of ~300 small ops is
here a handful of matmuls per layer and a few fused elementwise expressions:

- an MLP layer y = x W^T + b gives dW = dy^T x, db = sum_B dy, dx = dy W, and a ReLU passes dy
  where its output is positive (`mlp_backward`);
- the critic is evaluated once, on 2B rows, for both actors' actions, and only the action
  columns of its first layer are differentiated (the actor step needs dQ/da, not dQ/dtheta);
- a squashed-Gaussian sample a = tanh(m + sigma eps) with log-probability
  log pi = sum(-eps^2 / 2 - log sigma - log(2 pi) / 2) - sum 2 (log 2 - u - softplus(-2u)),
  u = m + sigma eps, gives, for upstream gradients g_a (of a) and g_l (of log pi),
      dm = g_a (1 - a^2) + 2 g_l tanh(u),
      d log sigma = (g_a (1 - a^2) + 2 g_l tanh(u)) sigma eps - g_l,
  and log sigma is clamped, so its gradient passes only inside [LOG_STD_MIN, LOG_STD_MAX]
  (`Sample.backward`);
- a temperature's loss -(log alpha (log pi + H)).mean() gives d log alpha = -mean(log pi + H).

It agrees with the autograd update to float32 rounding (tests/test_manual_update.py), not bit
for bit: its sums run in another order.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from common.algo import losses
from common.algo.gsac import METRICS, Batch, GSACLearner, UpdateMetrics
from common.algo.guidance import schedule_class
from common.algo.networks import LOG_STD_MAX, LOG_STD_MIN, SquashedGaussianActor, TwinCritic
from common.algo.optim import FusedAdam
from common.algo.transitions import replay_columns
from common.config import ConfigError, RunConfig

Layers = list[nn.Linear]
HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)
LOG_2 = math.log(2.0)
# a C++ wrapper calls the kernels: no Python between them
COMPILE_OPTIONS = {"cpp_wrapper": True}


def linears(module: nn.Module) -> Layers:
    """The Linear layers of an MLP, in order."""
    return [m for m in module.modules() if isinstance(m, nn.Linear)]


def mlp_forward(layers: Layers, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """The MLP's output and the input of each of its layers (kept for the backward pass)."""
    inputs = []
    last = len(layers) - 1
    for i, layer in enumerate(layers):
        inputs.append(x)
        x = torch.addmm(layer.bias, x, layer.weight.t())
        if i < last:
            x.relu_()
    return x, inputs


def mlp_backward(layers: Layers, inputs: list[torch.Tensor], dy: torch.Tensor,
                 param_grads: bool = True, input_columns: slice | None = None
                 ) -> tuple[list[torch.Tensor], torch.Tensor | None]:
    """Gradients of the layers' (weight, bias), in parameter order, and, where `input_columns`
    is given, of those columns of the MLP's input.

    MKL runs a product whose output has few columns several times slower than its transpose
    (a 128 x 27 dW: 64 against 41 us, one thread): a layer narrower in than out takes its dW as
    (x^T dy)^T, and the few input columns' gradient multiplies by a column-major copy of them."""
    grads: list[torch.Tensor] = []
    for i in range(len(layers) - 1, -1, -1):
        weight, x = layers[i].weight, inputs[i]
        if param_grads:
            d_weight = (x.t().mm(dy).t().contiguous() if x.shape[1] < dy.shape[1]
                        else dy.t().mm(x))
            grads[:0] = [d_weight, dy.sum(0)]
        if i > 0:
            dy = torch.ops.aten.threshold_backward(dy.mm(weight), x, 0.0)
    if input_columns is None:
        return grads, None
    return grads, dy.mm(weight[:, input_columns].t().contiguous().t())


def adam_in_torch_ops(optimizer: FusedAdam, grads: list[torch.Tensor]) -> None:
    """The step torch._fused_adam_ makes (torch.optim.Adam, no weight decay), on the same
    state, written in torch ops: m <- lerp(m, g, 1 - b1), v <- b2 v + (1 - b2) g^2,
    p <- p - lr / (1 - b1^t) m / (sqrt(v) / sqrt(1 - b2^t) + eps). Equal to float32 rounding."""
    b1, b2 = optimizer.betas
    optimizer.step_count.add_(1)
    step_size = optimizer.lr / (1 - b1 ** optimizer.step_count)
    bias_correction2_sqrt = (1 - b2 ** optimizer.step_count).sqrt()
    for p, g, m, v in zip(optimizer.params, grads, optimizer.exp_avgs, optimizer.exp_avg_sqs):
        m.lerp_(g, 1 - b1)
        v.mul_(b2).addcmul_(g, g, value=1 - b2)
        p.sub_(step_size * m / (v.sqrt() / bias_correction2_sqrt + optimizer.eps))


class Sample:
    """One reparameterised squashed-Gaussian sample of an actor, with what its backward needs."""

    def __init__(self, actor: SquashedGaussianActor, x: torch.Tensor, noise: torch.Tensor):
        self.layers = linears(actor.body)
        out, self.inputs = mlp_forward(self.layers, x)
        self.mean, raw_log_std = out.chunk(2, dim=-1)
        self.log_std = raw_log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
        self.inside = (raw_log_std >= LOG_STD_MIN) & (raw_log_std <= LOG_STD_MAX)
        self.std_noise = self.log_std.exp() * noise
        pre_tanh = self.mean + self.std_noise
        self.action = torch.tanh(pre_tanh)
        gauss_logp = (-0.5 * noise ** 2 - self.log_std - HALF_LOG_2PI).sum(-1)
        squash = (2.0 * (LOG_2 - pre_tanh - nn.functional.softplus(-2.0 * pre_tanh))).sum(-1)
        self.logp = gauss_logp - squash

    def backward(self, d_action: torch.Tensor, d_logp: torch.Tensor,
                 d_mean: torch.Tensor | None = None) -> list[torch.Tensor]:
        """Parameter gradients of the actor for upstream gradients of the action (B, A), the
        log-probability (B,) and, optionally, extra ones of the pre-tanh mean (B, A)."""
        d_logp = d_logp.unsqueeze(-1)
        # d a/du = 1 - a^2 and d log pi/du = 2 tanh(u) = 2 a, with a = tanh(u)
        d_pre = d_action * (1.0 - self.action ** 2) + 2.0 * d_logp * self.action
        mean_grad = d_pre if d_mean is None else d_pre + d_mean
        log_std_grad = (d_pre * self.std_noise - d_logp) * self.inside
        grads, _ = mlp_backward(self.layers, self.inputs, torch.cat([mean_grad, log_std_grad], -1))
        return grads


class CriticPass:
    """Both Q heads on (x, a), with what the backward to parameters or to `a` needs."""

    def __init__(self, critic: TwinCritic, x: torch.Tensor, action: torch.Tensor):
        xa = torch.cat([x, action], dim=-1)
        self.heads = [linears(critic.q1), linears(critic.q2)]
        self.action_columns = slice(x.shape[-1], None)
        outs = [mlp_forward(layers, xa) for layers in self.heads]
        self.q = [out.squeeze(-1) for out, _ in outs]
        self.inputs = [inputs for _, inputs in outs]

    def param_grads(self, d_q: list[torch.Tensor]) -> list[torch.Tensor]:
        """Gradients of every critic parameter (q1's, then q2's) for upstream dQ_i (B,)."""
        grads: list[torch.Tensor] = []
        for layers, inputs, dq in zip(self.heads, self.inputs, d_q):
            grads += mlp_backward(layers, inputs, dq.unsqueeze(-1))[0]
        return grads

    def min_q_action_grad(self, d_min_q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """min(Q1, Q2) and its gradient w.r.t. `a` for upstream d min (B,); at a tie each
        head takes half, as torch.min's backward does."""
        q1, q2 = self.q
        first = torch.where(q1 == q2, 0.5, (q1 < q2).float()) * d_min_q
        d_action = None
        for layers, inputs, dq in zip(self.heads, self.inputs, (first, d_min_q - first)):
            _, dx = mlp_backward(layers, inputs, dq.unsqueeze(-1), param_grads=False,
                                 input_columns=self.action_columns)
            d_action = dx if d_action is None else d_action + dx
        return torch.min(q1, q2), d_action


class ManualGradientGSACLearner(GSACLearner):
    """GSACLearner whose `update` computes every gradient by hand (see the module docstring):
    the same step as `GSACLearner.update` in common/algo/gsac.py, the specification to read.

    `compiled`: the whole update but its noise draws is one torch.compile graph (Inductor
    fuses the elementwise tails and the Adam and Polyak steps; the matmuls stay MKL's): one
    graph, not three graphs and eager Adam steps. Dynamo's guards (hundreds: every parameter
    and optimiser state) run only when the minibatch's layout differs from the last guarded
    call's; otherwise the graph that call chose runs with its guards skipped (`run_steps`).
    """

    def __init__(self, cfg: RunConfig, compiled: bool = False):
        super().__init__(cfg)
        self.compiled = compiled
        self._guarded_layout: tuple | None = None  # the inputs' layout at the last guarded call
        if compiled:
            self._steps = torch.compile(self._steps, fullgraph=True, dynamic=False,
                                        options=COMPILE_OPTIONS)

    def compile_now(self) -> None:
        """Compile the update's graph (a no-op unless `compiled`) with one update of a
        throwaway learner on a zero batch, the process's random state left as it was: the first
        real update then finds them compiled (Inductor's code does not depend on the weights)."""
        if not self.compiled:
            return
        n = self.cfg.sac.batch_size
        zeros = {k: torch.zeros(n, *shape) for k, shape in replay_columns(self.cfg).items()}
        lam = torch.zeros(n) if schedule_class(self.cfg.guidance).per_row else 0.0
        try:
            with torch.random.fork_rng():
                ManualGradientGSACLearner(self.cfg, compiled=True).update(zeros, lam)
        except Exception as exc:  # Inductor's errors are many kinds; all mean the same here
            why = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise ConfigError(f"sac.update: compiled, but torch.compile fails here ({why}); "
                              "--set sac.update=manual needs no compiler") from exc

    @torch.no_grad()
    def update(self, batch: Batch, lam: float | torch.Tensor) -> UpdateMetrics:
        """One gradient step on every network, in the order of paper Algorithm 1, then the
        Polyak target update; `lam` is lambda_t, or one lambda_i per row."""
        n, a_dim = batch["reward"].shape[0], self.control.action_dim
        # the autograd update's draws, in its order: the TD target's actor, then the actors'
        noises = [torch.randn(n, a_dim) for _ in range(2 + self.guided)]
        metrics = self.run_steps(batch, torch.as_tensor(lam, dtype=torch.float32), noises)
        self.updates += 1
        return UpdateMetrics({k: metrics[k] for k in METRICS if k in metrics})

    def run_steps(self, batch: Batch, lam: torch.Tensor, noises: list[torch.Tensor]
                  ) -> dict[str, torch.Tensor]:
        """`_steps`; compiled, with Dynamo's guards skipped while the inputs' layout (names,
        shapes, dtypes) is the last guarded call's. Everything else the guards check is fixed
        for a learner's life: its modules, the optimisers' tensors, the config's constants."""
        if not self.compiled:
            return self._steps(batch, lam, noises)
        layout = (tuple((k, v.shape, v.dtype) for k, v in batch.items()), lam.shape,
                  tuple(n.shape for n in noises))
        if layout == self._guarded_layout:
            with torch.compiler.set_stance(skip_guard_eval_unsafe=True):
                return self._steps(batch, lam, noises)
        metrics = self._steps(batch, lam, noises)
        self._guarded_layout = layout
        return metrics

    def _steps(self, batch: Batch, lam: torch.Tensor, noises: list[torch.Tensor]
               ) -> dict[str, torch.Tensor]:
        """The critic, actor and distillation steps and the target update; their metrics."""
        grads, metrics = self._critic_grads(batch, noises[0])
        self._adam("critic", grads)
        grads, actor_metrics, distill_forward = self._actor_grads(batch, lam, noises[1:])
        self._adam("actors", grads)
        metrics.update(actor_metrics)
        metrics["alpha_control"] = self.control_temp.alpha
        if self.guided:
            metrics["alpha_guiding"] = self.guiding_temp.alpha
            grads, metrics["distill_loss"] = self._distill_grads(batch, *distill_forward)
            self._adam("distill", grads)
        losses.polyak_update(self.critic_target, self.critic, self.cfg.sac.tau)
        return metrics

    def _adam(self, group: str, grads: list[torch.Tensor]) -> None:
        """One Adam step of an optimiser group: the fused kernel, or, compiled (the kernel does
        not trace), the same step in torch ops that Inductor fuses into the graph."""
        optimizer = self.optimizers[group]
        if self.compiled:
            adam_in_torch_ops(optimizer, grads)
        else:
            optimizer.step(grads)

    def _critic_grads(self, batch: Batch, noise: torch.Tensor
                      ) -> tuple[list[torch.Tensor], dict[str, torch.Tensor]]:
        """The critic's gradients (q1's, then q2's parameters) and its metrics."""
        target_actor, target_temp = ((self.guiding, self.guiding_temp) if self.guided
                                     else (self.control, self.control_temp))
        next_x = self._critic_x(batch, "next_")
        following = Sample(target_actor, next_x, noise)
        next_q1, next_q2 = CriticPass(self.critic_target, next_x, following.action).q
        target = losses.td_target(batch["reward"], batch["terminal"], next_q1, next_q2,
                                  following.logp, target_temp.alpha, self.cfg.sac.gamma)
        critic = CriticPass(self.critic, self._critic_x(batch), batch["action"])
        q1, q2 = critic.q
        scale = 2.0 / q1.shape[0]
        grads = critic.param_grads([(q1 - target) * scale, (q2 - target) * scale])
        return grads, {"critic_loss": losses.critic_loss(q1, q2, target), "q_mean": q1.mean()}

    def _actor_grads(self, batch: Batch, lam: torch.Tensor, noises: list[torch.Tensor]
                     ) -> tuple[list[torch.Tensor], dict[str, torch.Tensor],
                                tuple[torch.Tensor, list[torch.Tensor]] | None]:
        """Gradients of the actors and temperatures, in the optimiser's order, against the
        updated critic; their metrics; and D's forward on h_t (guided methods) for its step."""
        critic_x = self._critic_x(batch)
        n = critic_x.shape[0]
        actors = [(self.control, self.control_temp, batch["history"])]
        if self.guided:
            actors.insert(0, (self.guiding, self.guiding_temp, batch["state"]))
        samples = [Sample(actor, x, noise) for (actor, _, x), noise in zip(actors, noises)]
        critic = CriticPass(self.critic, critic_x.repeat(len(samples), 1),
                            torch.cat([s.action for s in samples]))
        # d loss / d min Q = -1/B on every actor's rows
        min_q, d_actions = critic.min_q_action_grad(torch.full((n * len(samples),), -1.0 / n))
        metrics: dict[str, torch.Tensor] = {}
        grads: dict[str, list[torch.Tensor]] = {}
        distill_forward = None
        for k, ((actor, temp, _), sample) in enumerate(zip(actors, samples)):
            name = "control" if actor is self.control else "guiding"
            alpha = temp.alpha
            loss = losses.max_entropy_actor_loss(min_q[k * n:(k + 1) * n], sample.logp, alpha)
            d_mean = None
            if name == "control" and self.guided:
                distilled, inputs = mlp_forward(linears(self.distill.body), batch["history"])
                distilled = distilled.tanh()
                distill_forward = (distilled, inputs)
                c_mean = sample.mean.tanh()
                gap = losses.distillation_penalty(c_mean, distilled)
                loss = loss + losses.weighted_distillation_penalty(c_mean, distilled, lam)
                row_lam = lam.unsqueeze(-1) if lam.ndim == 1 else lam
                d_mean = (2.0 / n) * row_lam * (c_mean - distilled) * (1.0 - c_mean ** 2)
                metrics["distill_gap"] = gap
            grads[name] = sample.backward(d_actions[k * n:(k + 1) * n], (alpha / n).expand(n),
                                          d_mean)
            grads[name + "_temp"] = [-(sample.logp + temp.target_entropy).mean()]
            metrics[name + "_loss"] = loss
        metrics["control_entropy"] = -samples[-1].logp.mean()
        order = ["control", "control_temp"] + (["guiding", "guiding_temp"] if self.guided else [])
        return [g for name in order for g in grads[name]], metrics, distill_forward

    def _distill_grads(self, batch: Batch, distilled: torch.Tensor, inputs: list[torch.Tensor]
                       ) -> tuple[list[torch.Tensor], torch.Tensor]:
        """D's gradients and loss: its forward before its step, regressed onto the updated
        pi_g's deterministic action."""
        teacher = self.guiding.deterministic(batch["state"])
        loss = losses.distillation_loss(distilled, teacher)
        d_out = (2.0 / distilled.shape[0]) * (distilled - teacher) * (1.0 - distilled ** 2)
        return mlp_backward(linears(self.distill.body), inputs, d_out)[0], loss
