"""Validation of a RunConfig, one function per section; each error names its field."""

from __future__ import annotations

import math

from common.config import presets
from common.config.schema import (
    ENSEMBLE_TARGETS,
    ENV_IDS,
    OCCLUSION_MODES,
    PLACEMENTS,
    POMDP_LEVELS,
    STRAIGHT_ENV_IDS,
    UPDATE_MODES,
    ConfigError,
    RunConfig,
)


def _require(ok: bool, path: str, message: str) -> None:
    if not ok:
        raise ConfigError(f"{path}: {message}")


def _positive(value: float, path: str) -> None:
    _require(isinstance(value, (int, float)) and math.isfinite(value) and value > 0,
             path, f"must be > 0, got {value!r}")


def validate_env(cfg: RunConfig) -> None:
    env = cfg.env
    _require(env.env_id in ENV_IDS, "env.env_id", f"must be one of {ENV_IDS}, got {env.env_id!r}")
    _require(not env.accelerated or env.env_id in STRAIGHT_ENV_IDS, "env.accelerated",
             f"the accelerated simulator covers {' and '.join(STRAIGHT_ENV_IDS)} only; "
             f"{env.env_id} runs with env.accelerated=false")
    _positive(env.policy_frequency, "env.policy_frequency")
    _require(env.observed_vehicles >= 1, "env.observed_vehicles", "must be >= 1")
    for key in ("observation", "action"):
        _require(key not in env.highway_config, f"env.highway_config.{key}",
                 "is fixed by the POMDP wrapper (Kinematics, ContinuousAction)")


def validate_pomdp(cfg: RunConfig) -> None:
    pomdp = cfg.pomdp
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
    if pomdp.level == "blackout":
        _require(pomdp.occlusion_mode == "blackout", "pomdp.occlusion_mode",
                 f"must be blackout at level blackout, got {pomdp.occlusion_mode!r}")
    if pomdp.occlusion_mode == "blackout":
        _require(0.0 <= pomdp.blind_occlusion_prob < 1.0, "pomdp.blind_occlusion_prob",
                 "must be in [0, 1)")
        _require(math.isfinite(pomdp.blind_noise_std) and pomdp.blind_noise_std >= 0,
                 "pomdp.blind_noise_std", "must be >= 0")
        for name in ("mean_clear_steps", "mean_blind_steps"):
            _require(getattr(pomdp, name) >= 1.0, f"pomdp.{name}", "must be >= 1 step")
    _require(pomdp.history_length >= 1, "pomdp.history_length", "must be >= 1")


def validate_sac(cfg: RunConfig) -> None:
    sac = cfg.sac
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


def validate_ensemble(cfg: RunConfig) -> None:
    ens = cfg.ensemble
    for name in ("num_members", "hidden_size", "num_layers", "batch_size", "buffer_size"):
        _require(getattr(ens, name) >= 1, f"ensemble.{name}", "must be >= 1")
    _positive(ens.lr, "ensemble.lr")
    _require(isinstance(ens.train_start, int) and ens.train_start >= 0, "ensemble.train_start",
             f"must be an integer >= 0, got {ens.train_start!r}")
    _require(ens.target in ENSEMBLE_TARGETS, "ensemble.target",
             f"must be one of {ENSEMBLE_TARGETS}, got {ens.target!r}")
    if not cfg.sac.guided:
        _require(not ens.enabled or ens.target == "obs", "ensemble.target",
                 "must be 'obs' when sac.guided is false (no privileged state)")


def validate_recurrent(cfg: RunConfig) -> None:
    rec = cfg.recurrent
    for name in ("gru_size", "observation_embed", "action_embed", "reward_embed", "sequence_length"):
        _require(getattr(rec, name) >= 1, f"recurrent.{name}", "must be >= 1")
    if not rec.enabled:
        return
    L = rec.sequence_length
    _require(cfg.sac.batch_size % L == 0, "recurrent.sequence_length",
             f"must divide sac.batch_size ({cfg.sac.batch_size}), got {L}")
    _require(cfg.sac.buffer_size >= L * cfg.cluster.actors * cfg.cluster.envs_per_actor,
             "sac.buffer_size", "must hold a subsequence of every env of every actor")
    _require(not cfg.sac.guided, "sac.guided", "must be false with recurrent.enabled (no teacher)")
    _require(cfg.pomdp.history_length == 1, "pomdp.history_length",
             "must be 1 with recurrent.enabled (the GRU is the memory)")
    _require(not cfg.ensemble.enabled, "ensemble.enabled", "must be false with recurrent.enabled")
    _require(cfg.sac.update == "autograd", "sac.update",
             f"must be 'autograd' with recurrent.enabled (GRU-SAC has no hand-written gradients), "
             f"got {cfg.sac.update!r}")


def validate_guidance(cfg: RunConfig) -> None:
    """The schedule's numbers; which modes exist and what each needs is the schedules' own
    check (common.algo.guidance.check)."""
    gd = cfg.guidance
    _require(0.0 <= gd.lambda_min <= gd.lambda_max, "guidance.lambda_min",
             f"must satisfy 0 <= lambda_min <= lambda_max ({gd.lambda_max})")
    _require(gd.lambda_fixed >= 0, "guidance.lambda_fixed", "must be >= 0")
    _require(gd.warmup_steps >= 2, "guidance.warmup_steps", "must be >= 2")
    _require(0 <= gd.low_percentile < gd.high_percentile <= 100, "guidance.low_percentile",
             "must satisfy 0 <= low_percentile < high_percentile <= 100")


def validate_train(cfg: RunConfig) -> None:
    tr = cfg.train
    _require(tr.total_steps >= 1, "train.total_steps", "must be >= 1")
    _require(tr.eval_every >= 1, "train.eval_every", "must be >= 1")
    _require(tr.eval_episodes >= 0, "train.eval_episodes", "must be >= 0")
    _positive(tr.updates_per_step, "train.updates_per_step")
    _require(tr.log_every >= 1, "train.log_every", "must be >= 1")
    _require(tr.progress_every >= 1, "train.progress_every", "must be >= 1")
    _require(tr.torch_threads >= 1, "train.torch_threads", "must be >= 1")
    _require(tr.checkpoint_every >= 0, "train.checkpoint_every", "must be >= 0 (0: no checkpoints)")
    _require(isinstance(tr.seed, int) and tr.seed >= 0, "train.seed", "must be an integer >= 0")


def validate_cluster(cfg: RunConfig) -> None:
    cl = cfg.cluster
    for name in ("actors", "envs_per_actor", "publish_every", "weights_every",
                 "ensemble_weights_every", "actor_lead", "inbox_capacity"):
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


SECTIONS = (validate_env, validate_pomdp, validate_sac, validate_ensemble, validate_recurrent,
            validate_guidance, validate_train, validate_cluster)


def validate(cfg: RunConfig) -> None:
    """Raise ConfigError naming the first field that is out of range or inconsistent."""
    _require(cfg.method in presets.PRESETS, "method", f"unknown method {cfg.method!r}")
    for section in SECTIONS:
        section(cfg)
    _require(all(c.isalnum() or c in "-_." for c in cfg.run_id), "run_id",
             f"may hold only letters, digits, '-', '_' and '.', got {cfg.run_id!r}")
    _require(all(c.isalnum() for c in cfg.repeat), "repeat",
             f"may hold only letters and digits, got {cfg.repeat!r}")
