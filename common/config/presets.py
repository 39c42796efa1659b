"""The methods as presets of the one config: each preset is a function that sets the fields
that make the method what it is (paper Sec. 4.1)."""

from __future__ import annotations

from common.config.schema import STRAIGHT_ENV_IDS, ConfigError, RunConfig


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


def _preset_bagsac_row(cfg: RunConfig) -> None:
    _preset_bagsac(cfg)
    cfg.guidance.mode = "per-row"


def _preset_gru_sac(cfg: RunConfig) -> None:
    _preset_sac(cfg)
    cfg.recurrent.enabled = True
    cfg.sac.update = "autograd"


PRESETS = {
    "sac": _preset_sac,
    "gsac": _preset_gsac,
    "fixed": _preset_fixed,
    "bagsac": _preset_bagsac,
    "linear": _preset_linear,
    "threshold": _preset_threshold,
    "bagsac-state": _preset_bagsac_state,
    "bagsac-row": _preset_bagsac_row,
    "gru-sac": _preset_gru_sac,
}


def preset(method: str, level: str = "mild", env_id: str = "highway-fast-v0", seed: int = 42,
           total_steps: int = 50_000) -> RunConfig:
    """The paper's configuration of `method` at a POMDP level; not yet validated."""
    if method not in PRESETS:
        raise ConfigError(f"method: unknown method {method!r}; choose one of {', '.join(PRESETS)}")
    cfg = RunConfig(method=method)
    apply_level(cfg, level)
    cfg.env.env_id = env_id
    cfg.env.accelerated = env_id in STRAIGHT_ENV_IDS  # stock highway-env elsewhere
    cfg.train.seed = seed
    cfg.train.total_steps = total_steps
    PRESETS[method](cfg)
    return cfg


def apply_level(cfg: RunConfig, level: str) -> None:
    """Set the POMDP level; level blackout also picks its occlusion mode."""
    cfg.pomdp.level = level
    if level == "blackout":
        cfg.pomdp.occlusion_mode = "blackout"


def env_short(env_id: str) -> str:
    """A short name for run ids: highway-v0 -> highway, highway-fast-v0 -> fast, merge-v0 -> merge."""
    return "highway" if env_id == "highway-v0" else env_id.removeprefix("highway-").removesuffix("-v0")
