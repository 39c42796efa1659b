"""The acting side: policies for inference and the env loop of Algorithm 1's interaction step.

On each env the guiding actor pi_g(a|s_t) acts on even steps and the control actor pi_c(a|h_t)
on odd steps; vanilla SAC has only the control actor and its transitions carry no state. A
recurrent control actor (GRU-SAC) carries a hidden state per env, reset at each episode's
start, and reads (o_t, a_{t-1}, r_{t-1}).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np
import torch
from torch import nn

from common.algo.gru_sac import RecurrentActor
from common.algo.networks import SquashedGaussianActor
from common.config import RunConfig
from common.env.pomdp import PomdpEnv, Step
from common.env.spec import ACTION_DIM, dims


class EpisodeRecorder(Protocol):
    """Whatever records an evaluation episode frame by frame (common.telemetry.scene)."""

    def begin(self, env: PomdpEnv, label: int) -> None: ...

    def frame(self, env: PomdpEnv, action: np.ndarray, out: Step) -> None: ...

    def end(self) -> None: ...


class ActingPolicy:
    """The actor networks used to act. The serial trainer shares the learner's modules; an actor
    process owns copies and loads the learner's published weights (`load`)."""

    def __init__(self, modules: dict[str, nn.Module], version: int = 0):
        self.control = modules["control"]
        self.guiding = modules.get("guiding")
        self.version = version
        self.recurrent = isinstance(self.control, RecurrentActor)

    def modules(self) -> dict[str, nn.Module | None]:
        """The actors by name, as published (None: a method without a guiding actor)."""
        return {"control": self.control, "guiding": self.guiding}

    @classmethod
    def fresh(cls, cfg: RunConfig) -> "ActingPolicy":
        """Untrained actors of the right shapes, for a process that will receive weights."""
        net = dict(hidden=cfg.sac.hidden_size, layers=cfg.sac.num_layers)
        widths = dims(cfg)
        modules: dict[str, nn.Module] = {
            "control": RecurrentActor(widths.history, widths.action, cfg) if cfg.recurrent.enabled
            else SquashedGaussianActor(widths.history, widths.action, **net)}
        if cfg.sac.guided:
            modules["guiding"] = SquashedGaussianActor(widths.state, widths.action, **net)
        return cls(modules)

    @torch.no_grad()
    def act(self, history: np.ndarray, state: np.ndarray | None = None,
            deterministic: bool = False) -> np.ndarray:
        """pi_g(.|state) when a state is given, else pi_c(.|history)."""
        if state is not None:
            actor, x = self.guiding, state
        else:
            actor, x = self.control, history
        inp = torch.from_numpy(x).unsqueeze(0)
        action = actor.deterministic(inp) if deterministic else actor(inp)[0]
        return action[0].numpy()

    def act_recurrent(self, obs: np.ndarray, prev_action: np.ndarray, prev_reward: np.ndarray,
                      hidden: torch.Tensor | None, deterministic: bool = False
                      ) -> tuple[np.ndarray, torch.Tensor]:
        """The recurrent control actor on a batch of envs (n, ·), prev_reward (n,), from their
        hidden states (1, n, H; None: zeros, episodes' starts): actions (n, A), new states."""
        action, hidden = self.control.act(torch.from_numpy(obs), torch.from_numpy(prev_action),
                                          torch.from_numpy(prev_reward), hidden, deterministic)
        return action.numpy(), hidden

    @torch.no_grad()
    def act_batch(self, histories: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """pi_c(.|h) for a batch of histories (n, history width) in one forward: (n, A)."""
        inp = torch.from_numpy(histories)
        return (self.control.deterministic(inp) if deterministic else self.control(inp)[0]).numpy()


@dataclass
class EpisodeStats:
    """One finished training or evaluation episode."""

    episode_return: float
    length: int
    crashed: bool
    mean_speed: float
    mean_abs_jerk: float  # |d(longitudinal acceleration)/dt| in m/s^3, averaged over steps


class EpisodeTracker:
    """Accumulates return, speed and longitudinal jerk over an episode."""

    def __init__(self, policy_frequency: int, acceleration_range: tuple[float, float]):
        self.dt = 1.0 / policy_frequency
        self.half_range = (acceleration_range[1] - acceleration_range[0]) / 2.0
        self.reset()

    def reset(self) -> None:
        self.ret, self.length, self.speed_sum, self.jerk_sum = 0.0, 0, 0.0, 0.0
        self.last_accel: float | None = None

    def add(self, action: np.ndarray, reward: float, speed: float) -> None:
        accel = float(action[0]) * self.half_range
        if self.last_accel is not None:
            self.jerk_sum += abs(accel - self.last_accel) / self.dt
        self.last_accel = accel
        self.ret += reward
        self.length += 1
        self.speed_sum += speed

    def finish(self, crashed: bool) -> EpisodeStats:
        stats = EpisodeStats(self.ret, self.length, crashed, self.speed_sum / max(self.length, 1),
                             self.jerk_sum / max(self.length - 1, 1))
        self.reset()
        return stats


def episode_tracker(env: PomdpEnv, cfg: RunConfig) -> EpisodeTracker:
    accel_range = getattr(env.env.unwrapped.action_type, "acceleration_range", (-5.0, 5.0))
    return EpisodeTracker(cfg.env.policy_frequency, tuple(accel_range))


class EnvLoop:
    """Steps one POMDP env with the alternating-actor protocol; one transition per call.

    It remembers the generators' state at the start of the current episode and the actions
    taken since: that is its checkpoint, since the simulation is deterministic given both (and,
    for a recurrent actor, its hidden state, which depends on the weights that acted).
    """

    def __init__(self, env: PomdpEnv, policy: ActingPolicy, cfg: RunConfig):
        self.env, self.policy, self.guided = env, policy, cfg.sac.guided
        self.blackout = cfg.pomdp.occlusion_mode == "blackout"
        self.tracker = episode_tracker(env, cfg)
        self.steps = 0
        self._new_episode(first=True)

    def _new_episode(self, first: bool = False) -> None:
        # the first reset seeds the generators: a new loop on the same seed starts there too
        self.episode_start = None if first else self.env.rng_state()
        self.state, self.history = self.env.reset()
        self.episode_actions: list[np.ndarray] = []
        # a recurrent actor's inputs besides o_t, and its hidden state (None: zeros)
        self.prev_action, self.prev_reward = np.zeros(ACTION_DIM, dtype=np.float32), 0.0
        self.memory: torch.Tensor | None = None

    def state_dict(self) -> dict:
        """The episode's starting generator states and actions so far, the step count, and a
        recurrent actor's hidden state."""
        state = {"steps": self.steps, "episode_start": self.episode_start,
                 "actions": np.asarray(self.episode_actions, dtype=np.float32).reshape(-1, ACTION_DIM)}
        if self.policy.recurrent:
            state["memory"] = None if self.memory is None else self.memory.numpy().copy()
        return state

    def load_state_dict(self, state: dict) -> None:
        """Re-simulate the checkpointed episode up to where it was (same env, same config)."""
        if state["episode_start"] is not None:
            self.env.set_rng_state(state["episode_start"])
            self.state, self.history = self.env.reset()
        self.tracker.reset()
        self.episode_start, self.episode_actions = state["episode_start"], []
        self.prev_action, self.prev_reward = np.zeros(ACTION_DIM, dtype=np.float32), 0.0
        for action in np.asarray(state["actions"], dtype=np.float32):
            out = self.env.step(action)
            self.tracker.add(action, out.reward, out.speed)
            self.episode_actions.append(action)
            self.state, self.history = out.state, out.history
            self.prev_action, self.prev_reward = action, out.reward
        self.steps = state["steps"]
        if self.policy.recurrent and state["memory"] is not None:
            self.memory = torch.from_numpy(np.asarray(state["memory"], dtype=np.float32))

    def guiding_turn(self) -> bool:
        """Whether the next step is the guiding actor's (even steps of a guided method)."""
        return self.guided and self.steps % 2 == 0

    def step(self) -> tuple[dict[str, np.ndarray | float], EpisodeStats | None]:
        """Act, step the env, and return the transition (and the episode's stats if it ended)."""
        use_guiding = self.guiding_turn()
        if self.policy.recurrent:
            actions, self.memory = self.policy.act_recurrent(
                self.history[None], self.prev_action[None],
                np.array([self.prev_reward], dtype=np.float32), self.memory)
            action = actions[0]
        else:
            action = self.policy.act(self.history, self.state if use_guiding else None)
        blind = self.env.obs_model.blind  # whether o_t, the newest row of h_t, is blind
        out = self.env.step(action)
        transition: dict[str, np.ndarray | float] = {
            "history": self.history, "action": action.astype(np.float32), "reward": out.reward,
            "terminal": float(out.terminated), "next_history": out.history,
        }
        if self.guided:
            transition.update(state=self.state, next_state=out.state)
        if self.blackout:
            transition["blind"] = float(blind)
        if self.policy.recurrent:
            transition.update(prev_action=self.prev_action, prev_reward=self.prev_reward,
                              first=float(not self.episode_actions))
            self.prev_action, self.prev_reward = transition["action"], out.reward
        self.tracker.add(action, out.reward, out.speed)
        self.episode_actions.append(transition["action"])
        self.steps += 1
        finished = None
        if out.terminated or out.truncated:
            finished = self.tracker.finish(out.crashed)
            self._new_episode()
        else:
            self.state, self.history = out.state, out.history
        return transition, finished


@dataclass
class SpellTally:
    """Evaluation steps split by spell (occlusion mode blackout): steps, rewards, speeds, and
    the crashes that happened in each kind of spell."""

    steps: dict[str, int] = field(default_factory=lambda: {"blind": 0, "clear": 0})
    reward: dict[str, float] = field(default_factory=lambda: {"blind": 0.0, "clear": 0.0})
    speed: dict[str, float] = field(default_factory=lambda: {"blind": 0.0, "clear": 0.0})
    crashes: dict[str, int] = field(default_factory=lambda: {"blind": 0, "clear": 0})

    def add(self, out: Step) -> None:
        kind = "blind" if out.blind else "clear"
        self.steps[kind] += 1
        self.reward[kind] += out.reward
        self.speed[kind] += out.speed
        self.crashes[kind] += int(out.crashed)

    def summary(self) -> dict[str, float]:
        """Per spell: steps, reward per step, mean speed, crashes."""
        out: dict[str, float] = {}
        for kind, steps in self.steps.items():
            out[f"{kind}_steps"] = steps
            out[f"{kind}_reward_per_step"] = self.reward[kind] / steps if steps else 0.0
            out[f"{kind}_mean_speed"] = self.speed[kind] / steps if steps else 0.0
            out[f"{kind}_crashes"] = self.crashes[kind]
        return out


@dataclass
class EvalResult:
    """The deterministic control actor over a set of evaluation episodes. `spells`: the same
    episodes inside and outside blind spells (SpellTally.summary), in occlusion mode
    blackout; empty otherwise."""

    mean_return: float
    std_return: float
    collision_rate: float
    mean_speed: float
    mean_length: float
    mean_abs_jerk: float
    returns: list[float]
    spells: dict[str, float] = field(default_factory=dict)


class RecurrentMemory:
    """The deterministic recurrent actor's inputs and hidden states for a set of evaluation
    episodes played together, by episode index (zeros at an episode's start)."""

    def __init__(self, policy: ActingPolicy):
        self.policy = policy
        self.prev_action: dict[int, np.ndarray] = {}
        self.prev_reward: dict[int, float] = {}
        self.hidden: dict[int, torch.Tensor] = {}

    def act(self, order: list[int], observed: np.ndarray) -> np.ndarray:
        """Actions of the episodes in `order` on their observations, one batched forward."""
        size = self.policy.control.encoder.size
        zeros = np.zeros(ACTION_DIM, dtype=np.float32)
        hidden = torch.stack([self.hidden.get(i, torch.zeros(size)) for i in order])[None]
        actions, hidden = self.policy.act_recurrent(
            observed, np.stack([self.prev_action.get(i, zeros) for i in order]),
            np.array([self.prev_reward.get(i, 0.0) for i in order], dtype=np.float32),
            hidden, deterministic=True)
        self.hidden.update(zip(order, hidden[0]))
        return actions

    def observe(self, i: int, action: np.ndarray, reward: float) -> None:
        """Episode i took `action` and got `reward`: its next step's a_{t-1}, r_{t-1}."""
        self.prev_action[i], self.prev_reward[i] = action.astype(np.float32), reward


def evaluate(policy: ActingPolicy, envs: Sequence[PomdpEnv], cfg: RunConfig, base_seed: int,
             scene: EpisodeRecorder | None = None, label: int = 0) -> EvalResult:
    """Run `train.eval_episodes` episodes of the deterministic control actor on o_t only, up to
    `len(envs)` at once: every step is one batched policy forward for all running episodes.

    Episode i is seeded `base_seed + i` (traffic, occlusion and noise), so every checkpoint of a
    run is scored on the same scenarios. A batched forward rounds differently from a one-row
    one, so the scores depend (in float32's last bits) on `len(envs)`, and are deterministic for
    it. With `scene`, the first episode is logged as a driving scene of the evaluation at env
    step `label`.
    """
    count = cfg.train.eval_episodes
    finished: dict[int, EpisodeStats] = {}
    spells = SpellTally()
    for first in range(0, count, len(envs)):
        running: dict[int, tuple[PomdpEnv, EpisodeTracker]] = {}
        histories: dict[int, np.ndarray] = {}
        memory = RecurrentMemory(policy) if policy.recurrent else None
        for env, i in zip(envs, range(first, min(count, first + len(envs)))):
            _, histories[i] = env.reset(seed=base_seed + i)
            running[i] = (env, episode_tracker(env, cfg))
        logging = scene is not None and first == 0
        if logging:
            scene.begin(running[0][0], label)
        while running:
            order = list(running)
            observed = np.stack([histories[i] for i in order])
            actions = (memory.act(order, observed) if memory is not None
                       else policy.act_batch(observed, deterministic=True))
            for i, action in zip(order, actions):
                env, tracker = running[i]
                out = env.step(action)
                if logging and i == 0:
                    scene.frame(env, action, out)
                tracker.add(action, out.reward, out.speed)
                spells.add(out)
                histories[i] = out.history
                if memory is not None:
                    memory.observe(i, action, out.reward)
                if out.terminated or out.truncated:
                    finished[i] = tracker.finish(out.crashed)
                    del running[i]
                    if logging and i == 0:
                        scene.end()
    episodes = [finished[i] for i in range(count)]
    returns = [e.episode_return for e in episodes]
    return EvalResult(
        mean_return=float(np.mean(returns)), std_return=float(np.std(returns)),
        collision_rate=float(np.mean([e.crashed for e in episodes])),
        mean_speed=float(np.mean([e.mean_speed for e in episodes])),
        mean_length=float(np.mean([e.length for e in episodes])),
        mean_abs_jerk=float(np.mean([e.mean_abs_jerk for e in episodes])),
        returns=returns,
        spells=spells.summary() if cfg.pomdp.occlusion_mode == "blackout" else {})
