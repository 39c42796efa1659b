"""GRU-SAC: SAC with a recurrent control actor and a recurrent twin critic (Ni et al. 2022,
"Recurrent model-free RL can be a strong baseline for many POMDPs"), no teacher, no D.

Each of the actor and the critic has its own GRU over the embedded (o_t, a_{t-1}, r_{t-1})
(separate RNNs: the design pomdp-baselines found strongest). An update trains on a batch of
subsequences of L consecutive steps of one env, each from a zero hidden state, every loss a
mean over the steps the mask keeps (those before the end of the subsequence's first episode).

Step j of a subsequence has hidden state h_j after inputs x_0..x_j, x_j = (o_j, a_{j-1},
r_{j-1}). Its successor's hidden state is one GRU step from h_j on (o_{j+1}, a_j, r_j), taken
from step j's own columns (next observation, action, reward), so a step that ends an episode
bootstraps from its own next observation, never from the next episode's first.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from common.algo import losses
from common.algo.gsac import METRICS, Batch, LearnerState, Temperature, UpdateMetrics
from common.algo.networks import SquashedGaussianActor, TwinCritic
from common.algo.optim import FusedAdam
from common.config import RecurrentConfig, RunConfig
from common.env.spec import dims


class RecurrentEncoder(nn.Module):
    """h_j = GRU(h_{j-1}, [e_o(o_j), e_a(a_{j-1}), e_r(r_{j-1})]), each embedding linear + ReLU."""

    def __init__(self, obs_dim: int, action_dim: int, cfg: RecurrentConfig):
        super().__init__()
        self.observation = nn.Sequential(nn.Linear(obs_dim, cfg.observation_embed), nn.ReLU())
        self.action = nn.Sequential(nn.Linear(action_dim, cfg.action_embed), nn.ReLU())
        self.reward = nn.Sequential(nn.Linear(1, cfg.reward_embed), nn.ReLU())
        width = cfg.observation_embed + cfg.action_embed + cfg.reward_embed
        self.gru = nn.GRU(width, cfg.gru_size)
        self.size = cfg.gru_size

    def forward(self, obs: torch.Tensor, prev_action: torch.Tensor, prev_reward: torch.Tensor,
                hidden: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Inputs (T, B, ·), prev_reward (T, B); from `hidden` (1, B, H), zeros if None: every
        step's hidden state (T, B, H) and the last (1, B, H)."""
        x = torch.cat([self.observation(obs), self.action(prev_action),
                       self.reward(prev_reward.unsqueeze(-1))], dim=-1)
        return self.gru(x, hidden)

    def successors(self, hidden: torch.Tensor, next_obs: torch.Tensor, action: torch.Tensor,
                   reward: torch.Tensor) -> torch.Tensor:
        """One GRU step from each of the (T, B, H) hidden states on its step's (o_{j+1}, a_j,
        r_j): the successors' hidden states, (T, B, H)."""
        t, b, h = hidden.shape
        flat = lambda v: v.reshape(1, t * b, *v.shape[2:])
        out, _ = self.forward(flat(next_obs), flat(action), flat(reward), flat(hidden).contiguous())
        return out.reshape(t, b, h)


class RecurrentActor(nn.Module):
    """pi(a | h_j): the squashed Gaussian of SAC on the actor's own GRU state."""

    def __init__(self, obs_dim: int, action_dim: int, cfg: RunConfig):
        super().__init__()
        self.encoder = RecurrentEncoder(obs_dim, action_dim, cfg.recurrent)
        self.head = SquashedGaussianActor(cfg.recurrent.gru_size, action_dim, cfg.sac.hidden_size,
                                          cfg.sac.num_layers)
        self.action_dim = action_dim

    @torch.no_grad()
    def act(self, obs: torch.Tensor, prev_action: torch.Tensor, prev_reward: torch.Tensor,
            hidden: torch.Tensor | None, deterministic: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """One step for a batch of envs: inputs (n, ·), prev_reward (n,), hidden (1, n, H) or
        None at the start; the actions (n, A) and the new hidden state."""
        out, hidden = self.encoder(obs[None], prev_action[None], prev_reward[None], hidden)
        features = out[0]
        action = self.head.deterministic(features) if deterministic else self.head(features)[0]
        return action, hidden


class RecurrentCritic(nn.Module):
    """Q1(h_j, a), Q2(h_j, a) on the critic's own GRU state."""

    def __init__(self, obs_dim: int, action_dim: int, cfg: RunConfig):
        super().__init__()
        self.encoder = RecurrentEncoder(obs_dim, action_dim, cfg.recurrent)
        self.heads = TwinCritic(cfg.recurrent.gru_size, action_dim, cfg.sac.hidden_size,
                                cfg.sac.num_layers)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The mean of x over the steps the mask keeps."""
    return (x * mask).sum() / mask.sum()


def hidden_states(encoder: RecurrentEncoder, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
    """Every step's hidden state from a zero start, and its successor's, both (L, B, H)."""
    h, _ = encoder(batch["history"], batch["prev_action"], batch["prev_reward"])
    return h, encoder.successors(h, batch["next_history"], batch["action"], batch["reward"])


class GRUSACLearner(LearnerState):
    """GRU-SAC's networks and optimisers; `update(batch)` is one step on a batch of
    subsequences (columns (L, B, ·) and their `mask`), the GSACLearner interface."""

    guided = False

    def __init__(self, cfg: RunConfig):
        self.cfg = cfg
        widths = dims(cfg)
        self.control = RecurrentActor(widths.history, widths.action, cfg)
        self.critic = RecurrentCritic(widths.history, widths.action, cfg)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.control_temp = Temperature(cfg.sac.init_alpha, -float(widths.action))
        self.optimizers = {
            "critic": FusedAdam(list(self.critic.parameters()), cfg.sac.lr),
            "actors": FusedAdam(list(self.control.parameters()) + list(self.control_temp.parameters()),
                                cfg.sac.lr)}
        self.updates = 0

    def modules(self) -> dict[str, nn.Module]:
        """Every network and temperature, the critic's target included."""
        return {"control": self.control, "critic": self.critic, "critic_target": self.critic_target,
                "control_temp": self.control_temp}

    def policy_modules(self) -> dict[str, nn.Module]:
        return {"control": self.control}

    def update(self, batch: Batch, lam: float = 0.0) -> UpdateMetrics:
        """The critic step, then the actor and temperature step against the updated critic,
        then the Polyak target update (`lam` is unused: there is no distillation term)."""
        mask, alpha = batch["mask"], self.control_temp.alpha
        inputs = (batch["history"], batch["prev_action"], batch["prev_reward"])
        successor_inputs = (batch["next_history"], batch["action"], batch["reward"])
        actor_h, _ = self.control.encoder(*inputs)  # the critic step leaves the actor as it is

        # Critic: Eq. 1 on the GRU states, the target from pi(.|h_{j+1}) and the target critic.
        with torch.no_grad():
            actor_next_h = self.control.encoder.successors(actor_h.detach(), *successor_inputs)
            next_action, next_logp, _ = self.control.head(actor_next_h)
            _, target_next_h = hidden_states(self.critic_target.encoder, batch)
            next_q1, next_q2 = self.critic_target.heads(target_next_h, next_action)
            target = losses.td_target(batch["reward"], batch["terminal"], next_q1, next_q2,
                                      next_logp, alpha, self.cfg.sac.gamma)
        q1, q2 = self.critic.heads(self.critic.encoder(*inputs)[0], batch["action"])
        critic_loss = masked_mean((q1 - target) ** 2, mask) + masked_mean((q2 - target) ** 2, mask)
        self.optimizers["critic"].minimise(critic_loss)

        # Actor and temperature on the actor's own GRU, against the updated critic's states.
        with torch.no_grad():
            critic_h, _ = self.critic.encoder(*inputs)
        action, logp, _ = self.control.head(actor_h)
        q = torch.min(*self.critic.heads(critic_h, action))
        control_loss = masked_mean(alpha * logp - q, mask)
        temp_loss = -masked_mean(self.control_temp.log_alpha * (logp.detach()
                                                                + self.control_temp.target_entropy), mask)
        self.optimizers["actors"].minimise(control_loss + temp_loss)
        losses.polyak_update(self.critic_target, self.critic, self.cfg.sac.tau)
        self.updates += 1
        metrics = {"critic_loss": critic_loss.detach(), "q_mean": masked_mean(q1.detach(), mask),
                   "control_loss": control_loss.detach(), "alpha_control": self.control_temp.alpha,
                   "control_entropy": -masked_mean(logp.detach(), mask)}
        return UpdateMetrics({k: metrics[k] for k in METRICS if k in metrics})
