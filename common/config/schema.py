"""The run configuration's schema: one typed dataclass per section, every tunable value of
a run exactly once."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

POMDP_LEVELS: dict[str, tuple[float, float]] = {
    # level: (noise sigma, per-vehicle occlusion probability), paper Table "POMDP levels"
    "full": (0.0, 0.0),
    "mild": (0.02, 0.10),
    "moderate": (0.05, 0.25),
    "severe": (0.10, 0.50),
    # occlusion mode blackout, whose clear spells are mild's and blind spells their own
    "blackout": (0.02, 0.10),
}
# highway-env scenarios the POMDP runs on; the accelerated simulator covers the straight
# highways, the others run on stock highway-env (env.accelerated false)
STRAIGHT_ENV_IDS = ("highway-v0", "highway-fast-v0")
ENV_IDS = STRAIGHT_ENV_IDS + ("merge-v0", "roundabout-v0", "intersection-v0")
OCCLUSION_MODES = ("iid", "markov", "blackout", "sight")  # sight: common/env/sight.py
UPDATE_MODES = ("autograd", "manual", "compiled")
PLACEMENTS = ("adaptive", "shared", "learner-alone")  # cluster.placement
ENSEMBLE_TARGETS = ("obs", "state")


class ConfigError(ValueError):
    """A config value is wrong; the message starts with the dotted field name."""


@dataclass
class EnvConfig:
    """The highway-env scenario. `highway_config` is merged into highway-env's own config."""

    env_id: str = "highway-fast-v0"
    policy_frequency: int = 5
    observed_vehicles: int = 5
    highway_config: dict[str, Any] = field(default_factory=dict)
    accelerated: bool = True  # common.env.fastsim's bit-identical simulator; false: stock highway-env
    # With accelerated: its C++ core (built by `make install`; where it cannot be used, one line
    # says why and the numpy path runs); false: the numpy path. Both are bit-identical.
    compiled: bool = True
    # The paper's "raw (unnormalized) kinematics features", read two ways. True: highway-env's
    # Kinematics normalisation (x, y, vx, vy mapped into [-1, 1]; sigma in those units, so
    # sigma 0.1 is ~20 m on x and ~8 m/s on vx). False: metres and m/s, sigma in metres and m/s.
    normalize: bool = True


@dataclass
class PomdpConfig:
    """Partial observability. `noise_std` / `occlusion_prob` left at None take the level's value."""

    level: str = "mild"
    noise_std: float | None = None
    occlusion_prob: float | None = None
    occlusion_mode: str = "iid"
    mean_burst_length: float = 3.0
    # blackout mode (common.env.spells): clear spells at the level, blind spells as below
    blind_occlusion_prob: float = 0.9
    blind_noise_std: float = 0.10  # the severe level's sigma
    mean_clear_steps: float = 40.0
    mean_blind_steps: float = 10.0
    history_length: int = 3

    @property
    def sigma(self) -> float:
        return POMDP_LEVELS[self.level][0] if self.noise_std is None else self.noise_std

    @property
    def p_occlude(self) -> float:
        return POMDP_LEVELS[self.level][1] if self.occlusion_prob is None else self.occlusion_prob

    @property
    def max_sigma(self) -> float:
        """The largest noise sigma of any observation: blind spells' too in blackout mode."""
        return max(self.sigma, self.blind_noise_std) if self.occlusion_mode == "blackout" \
            else self.sigma


@dataclass
class SACConfig:
    """Networks and optimisation shared by every method (paper Sec. 4.1)."""

    guided: bool = True  # False: vanilla SAC, one actor and the critic on o_t, no state anywhere
    hidden_size: int = 128
    num_layers: int = 2
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 256
    buffer_size: int = 50_000
    learning_starts: int = 256
    init_alpha: float = 0.2
    # how an update finds its gradients (same maths; tests/test_manual_update.py): "autograd",
    # "manual" (written out, common/algo/manual_gsac.py) or "compiled" (manual through torch.compile)
    update: str = "manual"


@dataclass
class EnsembleConfig:
    """Forward-model ensemble f_i(h_t, a_t) -> next obs or next state (paper Sec. 3.3.1)."""

    enabled: bool = False
    num_members: int = 5
    hidden_size: int = 64
    num_layers: int = 2
    lr: float = 3e-4
    batch_size: int = 256
    buffer_size: int = 50_000
    target: str = "obs"
    # env steps (transitions scored) before the members' first update; 0: from the first
    # transition. guidance.warmup_steps: the warmup's u_t, and so u_lo and u_hi, come from the
    # members at their random init
    train_start: int = 0


@dataclass
class RecurrentConfig:
    """GRU-SAC (preset gru-sac): a recurrent control actor and twin critic, each with its own
    GRU over the embedded (o_t, a_{t-1}, r_{t-1}), the design of Ni et al. 2022; no teacher."""

    enabled: bool = False
    gru_size: int = 128
    observation_embed: int = 64
    action_embed: int = 16
    reward_embed: int = 16
    # L: a minibatch is sac.batch_size transitions, as sac.batch_size / L subsequences of L
    # consecutive steps of one env, each from a zero hidden state, masked after an episode's end
    sequence_length: int = 16


@dataclass
class GuidanceConfig:
    """How lambda_t, the weight of the distillation term, is chosen."""

    mode: str = "adaptive"
    lambda_fixed: float = 0.1
    lambda_min: float = 0.01
    lambda_max: float = 0.5
    warmup_steps: int = 800
    # every guided schedule (fixed and linear too) holds lambda_max for the first warmup_steps:
    # the paper's "lambda_t held at lambda_max; the replay buffer is thus seeded identically
    # across guided methods" (Sec. 4.1). False: only adaptive and threshold have a warmup
    shared_warmup: bool = False
    low_percentile: float = 10.0
    high_percentile: float = 90.0


@dataclass
class TrainConfig:
    """Run length, seeding, evaluation protocol and logging cadence."""

    total_steps: int = 50_000
    seed: int = 42
    eval_every: int = 1_500
    eval_episodes: int = 5
    updates_per_step: float = 1.0
    log_every: int = 10
    progress_every: int = 500
    torch_threads: int = 1
    checkpoint_every: int = 5_000  # env steps between checkpoints (0: none); resume from the last
    eval_scene: bool = True  # log the first episode of each evaluation as a driving scene (rerun)


@dataclass
class ClusterConfig:
    """How the distributed program splits a run; the serial trainer ignores it."""

    actors: int = 2
    envs_per_actor: int = 1
    eval_actor: bool = True
    publish_every: int = 8  # transitions per message per actor
    weights_every: int = 20  # P: the learner publishes weights every P updates
    # per-row guidance: the ensemble publishes its forward models every this many env steps
    # scored, and the learner scores its minibatch rows with the newest
    ensemble_weights_every: int = 100
    progress_every_s: float = 0.25
    actor_lead: int = 256  # env steps an actor may run ahead of what the learner consumed
    actor_niceness: int = 10  # os.nice() of train and eval actors: the learner comes first
    # CPU affinity `make up` gives its processes (services/launcher/placement.py): "shared",
    # "learner-alone" (the learner on a CPU of its own), or "adaptive": whichever of the two
    # measures more env steps/s, probed again every minute
    placement: str = "adaptive"
    # the learner waits rather than update with a lambda_t computed more than this many env
    # steps before its own count (ensemble-driven schedules only; the measurements behind the
    # default are in docs/performance.md)
    max_lambda_lag: int = 256
    stall_timeout_s: float = 300.0  # the run fails when no env step or update happens this long
    lambda_timeout_s: float = 60.0  # ... or when lambda_t stops arriving while expected
    # `make up`'s router admits only the run's services (random usrpwd credentials per run) and
    # lets each do only its own part (access control); false: an open router, for debugging
    secure: bool = True
    # no actor may supply more than actor_share x total_steps / actors of the run's steps
    actor_share: float = 1.5
    inbox_capacity: int = 1024  # messages a subscription queues before zenoh holds back more


@dataclass
class RunConfig:
    """Everything a run needs; the serial trainer and every service read the same one."""

    method: str = "bagsac"
    run_id: str = ""
    repeat: str = ""  # a tag for a run made again beside an existing cell (its id ends -rep<tag>)
    runs_dir: str = "runs"
    env: EnvConfig = field(default_factory=EnvConfig)
    pomdp: PomdpConfig = field(default_factory=PomdpConfig)
    sac: SACConfig = field(default_factory=SACConfig)
    ensemble: EnsembleConfig = field(default_factory=EnsembleConfig)
    recurrent: RecurrentConfig = field(default_factory=RecurrentConfig)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def validate(self) -> "RunConfig":
        """This config, after checking every section (ConfigError names the first bad field)."""
        from common.config.validate import validate  # the checks need the whole schema
        validate(self)
        return self
