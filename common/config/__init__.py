"""Typed run configuration: one dataclass tree, method presets, validation.

Every tunable value of a run lives here exactly once. Services and the serial trainer all
build their components from a `RunConfig`; `validate()` names the offending field.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any

POMDP_LEVELS: dict[str, tuple[float, float]] = {
    # level: (noise sigma, per-vehicle occlusion probability), paper Table "POMDP levels"
    "full": (0.0, 0.0),
    "mild": (0.02, 0.10),
    "moderate": (0.05, 0.25),
    "severe": (0.10, 0.50),
}
ENV_IDS = ("highway-v0", "highway-fast-v0")
OCCLUSION_MODES = ("iid", "markov")
GUIDANCE_MODES = ("none", "fixed", "linear", "adaptive", "threshold")
UPDATE_MODES = ("autograd", "manual", "compiled")
PLACEMENTS = ("adaptive", "shared", "learner-alone")  # cluster.placement
ENSEMBLE_TARGETS = ("obs", "state")
KINEMATIC_FEATURES = ("presence", "x", "y", "vx", "vy")
FASTSIM_HIGHWAY_ENV = "1.12.1"  # the highway-env release common.env.fastsim mirrors bit for bit
ACTION_DIM = 2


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
    # The paper's "raw (unnormalized) kinematics features", read two ways. True: highway-env's
    # Kinematics normalisation (x, y, vx, vy mapped into [-1, 1]; sigma in those units, so
    # sigma 0.1 is ~20 m on x and ~8 m/s on vx). False: metres and m/s, sigma in metres and m/s.
    normalize: bool = True

    @property
    def state_dim(self) -> int:
        return self.observed_vehicles * len(KINEMATIC_FEATURES)


@dataclass
class PomdpConfig:
    """Partial observability. `noise_std` / `occlusion_prob` left at None take the level's value."""

    level: str = "mild"
    noise_std: float | None = None
    occlusion_prob: float | None = None
    occlusion_mode: str = "iid"
    mean_burst_length: float = 3.0
    history_length: int = 3

    @property
    def sigma(self) -> float:
        return POMDP_LEVELS[self.level][0] if self.noise_std is None else self.noise_std

    @property
    def p_occlude(self) -> float:
        return POMDP_LEVELS[self.level][1] if self.occlusion_prob is None else self.occlusion_prob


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


@dataclass
class GuidanceConfig:
    """How lambda_t, the weight of the distillation term, is chosen."""

    mode: str = "adaptive"
    lambda_fixed: float = 0.1
    lambda_min: float = 0.01
    lambda_max: float = 0.5
    warmup_steps: int = 800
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
    progress_every_s: float = 0.25
    actor_lead: int = 256  # env steps an actor may run ahead of what the learner consumed
    actor_niceness: int = 10  # os.nice() of train and eval actors: the learner comes first
    # CPU affinity `make up` gives its processes (services/launcher/placement.py): "shared",
    # "learner-alone" (the learner on a CPU of its own), or "adaptive": whichever of the two
    # measures more env steps/s, probed again every minute
    placement: str = "adaptive"
    # the learner waits rather than update with a lambda_t computed more than this many env
    # steps before its own count (ensemble-driven schedules only). At 64 the learner with the
    # compiled update waited on the ensemble 18% of the time (highway-fast-v0, 2 actors); at
    # 256 8%, the mean lag 34 steps (highway-v0: 10)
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
    runs_dir: str = "runs"
    env: EnvConfig = field(default_factory=EnvConfig)
    pomdp: PomdpConfig = field(default_factory=PomdpConfig)
    sac: SACConfig = field(default_factory=SACConfig)
    ensemble: EnsembleConfig = field(default_factory=EnsembleConfig)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)

    @property
    def history_dim(self) -> int:
        return self.pomdp.history_length * self.env.state_dim

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def validate(self) -> "RunConfig":
        validate(self)
        return self


def _preset_sac(cfg: RunConfig) -> None:
    cfg.sac.guided = False
    cfg.pomdp.history_length = 1
    cfg.guidance.mode = "none"


def _preset_gsac(cfg: RunConfig) -> None:
    cfg.guidance.mode = "fixed"
    cfg.guidance.lambda_fixed = 0.1
    cfg.ensemble.enabled = True  # diagnostic only: the paper plots GSAC's disagreement (Fig. 3a)


def _preset_fixed(cfg: RunConfig) -> None:
    cfg.guidance.mode = "fixed"
    cfg.guidance.lambda_fixed = 0.01


def _preset_bagsac(cfg: RunConfig) -> None:
    cfg.guidance.mode = "adaptive"
    cfg.ensemble.enabled = True


def _preset_linear(cfg: RunConfig) -> None:
    cfg.guidance.mode = "linear"


def _preset_threshold(cfg: RunConfig) -> None:
    cfg.guidance.mode = "threshold"
    cfg.ensemble.enabled = True


def _preset_bagsac_state(cfg: RunConfig) -> None:
    _preset_bagsac(cfg)
    cfg.ensemble.target = "state"


PRESETS = {
    "sac": _preset_sac,
    "gsac": _preset_gsac,
    "fixed": _preset_fixed,
    "bagsac": _preset_bagsac,
    "linear": _preset_linear,
    "threshold": _preset_threshold,
    "bagsac-state": _preset_bagsac_state,
}


def preset(method: str, level: str = "mild", env_id: str = "highway-fast-v0", seed: int = 42,
           total_steps: int = 50_000) -> RunConfig:
    """The paper's configuration of `method` at a POMDP level; not yet validated."""
    if method not in PRESETS:
        raise ConfigError(f"method: unknown method {method!r}; choose one of {', '.join(PRESETS)}")
    cfg = RunConfig(method=method)
    cfg.pomdp.level = level
    cfg.env.env_id = env_id
    cfg.train.seed = seed
    cfg.train.total_steps = total_steps
    PRESETS[method](cfg)
    return cfg


def env_short(env_id: str) -> str:
    """A short name for run ids: highway-v0 -> highway, highway-fast-v0 -> fast."""
    return "highway" if env_id == "highway-v0" else env_id.removeprefix("highway-").removesuffix("-v0")


def _coerce(path: str, value: Any, hint: Any) -> Any:
    """Convert `value` (possibly a CLI string) to the field type `hint`, or raise naming `path`."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
            return None
        hint = next(arg for arg in typing.get_args(hint) if arg is not type(None))
    if hint is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "1", "yes", "false", "0", "no"):
            return value.lower() in ("true", "1", "yes")
        raise ConfigError(f"{path}: expected true/false, got {value!r}")
    if typing.get_origin(hint) is dict:
        if isinstance(value, str):
            try:
                value = json.loads(value)
            except json.JSONDecodeError as exc:
                raise ConfigError(f"{path}: expected a JSON object, got {value!r}") from exc
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: expected a mapping, got {value!r}")
        return value
    if hint in (int, float):
        try:
            if isinstance(value, bool):
                raise ValueError
            number = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{path}: expected a number, got {value!r}") from None
        if hint is int:
            if not number.is_integer():
                raise ConfigError(f"{path}: expected an integer, got {value!r}")
            return int(number)
        return number
    if not isinstance(value, str):
        raise ConfigError(f"{path}: expected a string, got {value!r}")
    return value


def set_field(cfg: RunConfig, dotted: str, value: Any) -> None:
    """Set `cfg.<dotted>` from a (string) value, converting to the field's declared type."""
    node: Any = cfg
    parts = dotted.split(".")
    for i, name in enumerate(parts):
        hints = typing.get_type_hints(type(node))
        if name not in hints:
            prefix = ".".join(parts[:i]) or "config"
            raise ConfigError(f"{dotted}: unknown field {name!r} in {prefix} "
                              f"(known: {', '.join(hints)})")
        if dataclasses.is_dataclass(hints[name]):
            if i == len(parts) - 1:
                raise ConfigError(f"{dotted}: is a section; set one of its fields")
            node = getattr(node, name)
        elif i == len(parts) - 1:
            setattr(node, name, _coerce(dotted, value, hints[name]))
        else:
            raise ConfigError(f"{dotted}: {'.'.join(parts[:i + 1])} is not a section")


def update_from_dict(cfg: RunConfig, values: dict[str, Any]) -> RunConfig:
    """Apply a nested mapping (e.g. a saved config.json) onto `cfg`; unknown keys are errors."""
    for key, value in values.items():
        if isinstance(value, dict) and dataclasses.is_dataclass(getattr(cfg, key, None)):
            for inner_key, inner_value in value.items():
                set_field(cfg, f"{key}.{inner_key}", inner_value)
        else:
            set_field(cfg, key, value)
    return cfg


def from_dict(values: dict[str, Any]) -> RunConfig:
    """Rebuild a RunConfig from `to_dict()` output, validated."""
    return update_from_dict(RunConfig(), values).validate()


# Fields that may differ between the processes of one run: they change speed or paths, not
# results (env.accelerated's trajectories are bit-identical to stock highway-env's).
PROCESS_LOCAL_FIELDS = ("runs_dir", "train.progress_every", "train.torch_threads",
                        "env.accelerated", "cluster.placement")


def _flatten(values: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, dict) and key != "highway_config":
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


MISSING = object()  # what `lookup(..., MISSING)` returns for an absent field
_REQUIRED = object()


def lookup(values: dict[str, Any], dotted: str, default: Any = _REQUIRED) -> Any:
    """`values["a"]["b"]` for "a.b" in a nested dict (e.g. `to_dict()`); `default` if absent."""
    node: Any = values
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            if default is _REQUIRED:
                raise KeyError(dotted)
            return default
        node = node[part]
    return node


def config_differences(mine: dict[str, Any], theirs: dict[str, Any]) -> list[str]:
    """Fields (dotted) where two configs of one run disagree, ignoring process-local ones."""
    a, b = _flatten(mine), _flatten(theirs)
    return sorted(k for k in set(a) | set(b)
                  if k not in PROCESS_LOCAL_FIELDS and a.get(k) != b.get(k))


def highway_env_version() -> str:
    """The installed highway-env release."""
    return importlib.metadata.version("highway-env")


def check_accelerated(env: EnvConfig) -> None:
    """ConfigError unless accelerated mode is off or runs on the highway-env it mirrors."""
    installed = highway_env_version()
    _require(not env.accelerated or installed == FASTSIM_HIGHWAY_ENV, "env.accelerated",
             f"the accelerated simulator mirrors highway-env {FASTSIM_HIGHWAY_ENV}, but "
             f"{installed} is installed; --set env.accelerated=false runs stock highway-env")


def _require(ok: bool, path: str, message: str) -> None:
    if not ok:
        raise ConfigError(f"{path}: {message}")


def _positive(value: float, path: str) -> None:
    _require(isinstance(value, (int, float)) and math.isfinite(value) and value > 0,
             path, f"must be > 0, got {value!r}")


def validate(cfg: RunConfig) -> None:
    """Raise ConfigError naming the first field that is out of range or inconsistent."""
    _require(cfg.method in PRESETS, "method", f"unknown method {cfg.method!r}")
    env, pomdp, sac, ens, gd, tr = cfg.env, cfg.pomdp, cfg.sac, cfg.ensemble, cfg.guidance, cfg.train
    _require(env.env_id in ENV_IDS, "env.env_id", f"must be one of {ENV_IDS}, got {env.env_id!r}")
    _positive(env.policy_frequency, "env.policy_frequency")
    _require(env.observed_vehicles >= 1, "env.observed_vehicles", "must be >= 1")
    check_accelerated(env)
    for key in ("observation", "action"):
        _require(key not in env.highway_config, f"env.highway_config.{key}",
                 "is fixed by the POMDP wrapper (Kinematics, ContinuousAction)")

    _require(pomdp.level in POMDP_LEVELS, "pomdp.level",
             f"must be one of {tuple(POMDP_LEVELS)}, got {pomdp.level!r}")
    _require(math.isfinite(pomdp.sigma) and pomdp.sigma >= 0, "pomdp.noise_std", "must be >= 0")
    _require(0.0 <= pomdp.p_occlude < 1.0, "pomdp.occlusion_prob", "must be in [0, 1)")
    _require(pomdp.occlusion_mode in OCCLUSION_MODES, "pomdp.occlusion_mode",
             f"must be one of {OCCLUSION_MODES}, got {pomdp.occlusion_mode!r}")
    _require(pomdp.mean_burst_length >= 1.0, "pomdp.mean_burst_length", "must be >= 1 step")
    if pomdp.occlusion_mode == "markov" and pomdp.p_occlude > 0:
        _require(pomdp.mean_burst_length >= pomdp.p_occlude / (1 - pomdp.p_occlude),
                 "pomdp.mean_burst_length",
                 f"must be >= p/(1-p) = {pomdp.p_occlude / (1 - pomdp.p_occlude):.3g} "
                 "for the chain to reach the occlusion rate")
    _require(pomdp.history_length >= 1, "pomdp.history_length", "must be >= 1")

    for name in ("hidden_size", "num_layers", "batch_size", "buffer_size"):
        _require(getattr(sac, name) >= 1, f"sac.{name}", "must be >= 1")
    for name in ("lr", "init_alpha"):
        _positive(getattr(sac, name), f"sac.{name}")
    _require(0.0 < sac.gamma < 1.0, "sac.gamma", f"must be in (0, 1), got {sac.gamma!r}")
    _require(0.0 < sac.tau <= 1.0, "sac.tau", f"must be in (0, 1], got {sac.tau!r}")
    _require(sac.learning_starts >= sac.batch_size, "sac.learning_starts",
             f"must be >= sac.batch_size ({sac.batch_size})")
    _require(sac.buffer_size >= sac.batch_size, "sac.buffer_size", "must be >= sac.batch_size")
    _require(sac.update in UPDATE_MODES, "sac.update",
             f"must be one of {UPDATE_MODES}, got {sac.update!r}")

    for name in ("num_members", "hidden_size", "num_layers", "batch_size", "buffer_size"):
        _require(getattr(ens, name) >= 1, f"ensemble.{name}", "must be >= 1")
    _positive(ens.lr, "ensemble.lr")
    _require(ens.target in ENSEMBLE_TARGETS, "ensemble.target",
             f"must be one of {ENSEMBLE_TARGETS}, got {ens.target!r}")

    _require(gd.mode in GUIDANCE_MODES, "guidance.mode",
             f"must be one of {GUIDANCE_MODES}, got {gd.mode!r}")
    _require(0.0 <= gd.lambda_min <= gd.lambda_max, "guidance.lambda_min",
             f"must satisfy 0 <= lambda_min <= lambda_max ({gd.lambda_max})")
    _require(gd.lambda_fixed >= 0, "guidance.lambda_fixed", "must be >= 0")
    _require(gd.warmup_steps >= 2, "guidance.warmup_steps", "must be >= 2")
    _require(0 <= gd.low_percentile < gd.high_percentile <= 100, "guidance.low_percentile",
             "must satisfy 0 <= low_percentile < high_percentile <= 100")
    if gd.mode in ("adaptive", "threshold"):
        _require(ens.enabled, "ensemble.enabled", f"must be true for guidance.mode={gd.mode}")
    if not sac.guided:
        _require(gd.mode == "none", "guidance.mode", "must be 'none' when sac.guided is false")
        _require(not ens.enabled or ens.target == "obs", "ensemble.target",
                 "must be 'obs' when sac.guided is false (no privileged state)")
    else:
        _require(gd.mode != "none", "guidance.mode", "must not be 'none' when sac.guided is true")

    _require(tr.total_steps >= 1, "train.total_steps", "must be >= 1")
    _require(tr.eval_every >= 1, "train.eval_every", "must be >= 1")
    _require(tr.eval_episodes >= 0, "train.eval_episodes", "must be >= 0")
    _positive(tr.updates_per_step, "train.updates_per_step")
    _require(tr.log_every >= 1, "train.log_every", "must be >= 1")
    _require(tr.progress_every >= 1, "train.progress_every", "must be >= 1")
    _require(tr.torch_threads >= 1, "train.torch_threads", "must be >= 1")
    _require(tr.checkpoint_every >= 0, "train.checkpoint_every", "must be >= 0 (0: no checkpoints)")
    _require(isinstance(tr.seed, int) and tr.seed >= 0, "train.seed", "must be an integer >= 0")
    cl = cfg.cluster
    for name in ("actors", "envs_per_actor", "publish_every", "weights_every", "actor_lead",
                 "inbox_capacity"):
        _require(getattr(cl, name) >= 1, f"cluster.{name}", f"must be >= 1, got {getattr(cl, name)!r}")
    _positive(cl.progress_every_s, "cluster.progress_every_s")
    _require(cl.actor_share >= 1.0 and math.isfinite(cl.actor_share), "cluster.actor_share",
             f"must be >= 1 (1: an equal share each), got {cl.actor_share!r}")
    _positive(cl.stall_timeout_s, "cluster.stall_timeout_s")
    _positive(cl.lambda_timeout_s, "cluster.lambda_timeout_s")
    _require(cl.max_lambda_lag >= 0, "cluster.max_lambda_lag", f"must be >= 0, got {cl.max_lambda_lag!r}")
    _require(0 <= cl.actor_niceness <= 19, "cluster.actor_niceness", "must be in [0, 19]")
    _require(cl.placement in PLACEMENTS, "cluster.placement",
             f"must be one of {', '.join(PLACEMENTS)}, got {cl.placement!r}")
    _require(all(c.isalnum() or c in "-_." for c in cfg.run_id), "run_id",
             f"may hold only letters, digits, '-', '_' and '.', got {cfg.run_id!r}")
