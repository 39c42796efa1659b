"""lambda_t schedules: none, fixed, linear decay, adaptive (paper Eq. 5), threshold, and
per-row (Eq. 5 on each minibatch row's own disagreement).

A schedule is fed the env step t and (for the ensemble-driven ones) the disagreement u_t, and
returns lambda_t. Adaptive and threshold hold lambda_max through the warmup of W steps while
collecting u_t, then calibrate on those values.

Each schedule is one class that names its `guidance.mode` and says what it needs; defining the
class registers it (`SCHEDULES`), and everything else (config checks, message bounds, the
viewer's text and lines, the report) asks the registry. A new schedule is one class here plus
one preset in common/config/presets.py.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from common.config import ConfigError, GuidanceConfig, RunConfig

SCHEDULES: dict[str, type["Schedule"]] = {}  # guidance.mode -> its schedule class


class Schedule:
    """lambda_t as a function of the env step.

    Class attributes: `mode` (its guidance.mode), `needs_disagreement` (u_t drives it: the
    run needs the ensemble), `guides` (false only for no guidance: vanilla SAC), `bounded`
    (lambda_t stays in [lambda_min, lambda_max]), `calibrates` (a warmup of W steps) and
    `per_row` (each minibatch row gets its own lambda_i: `row_lambdas`).
    """

    mode: ClassVar[str]
    needs_disagreement: ClassVar[bool] = False
    guides: ClassVar[bool] = True
    bounded: ClassVar[bool] = False
    calibrates: ClassVar[bool] = False
    per_row: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "mode" in cls.__dict__:
            SCHEDULES[cls.mode] = cls

    @classmethod
    def from_config(cls, cfg: GuidanceConfig, total_steps: int) -> "Schedule":
        """The schedule a run's guidance section describes."""
        return cls(cfg)

    @classmethod
    def lambda_range(cls, cfg: GuidanceConfig) -> tuple[float, float]:
        """Every lambda_t the schedule can produce."""
        return cfg.lambda_min, cfg.lambda_max

    @classmethod
    def describe(cls, cfg: GuidanceConfig) -> str:
        """One line on what lambda_t does in this run, for the viewer's text panel."""
        raise NotImplementedError

    def __call__(self, env_step: int, u: float | None = None) -> float:
        raise NotImplementedError

    def calibration(self) -> dict[str, float]:
        """Reference values learned so far (u_lo, u_hi, tau); empty when there are none."""
        return {}

    def state_dict(self) -> dict:
        """What the schedule has learned (for a checkpoint); empty when it learns nothing."""
        return {}

    def load_state_dict(self, state: dict) -> None:
        """Restore `state_dict()`."""


class NoGuidance(Schedule):
    mode, guides = "none", False

    def __init__(self, cfg: GuidanceConfig | None = None):
        pass

    @classmethod
    def lambda_range(cls, cfg: GuidanceConfig) -> tuple[float, float]:
        return 0.0, 0.0

    @classmethod
    def describe(cls, cfg: GuidanceConfig) -> str:
        return "none (vanilla SAC: no guiding actor, no distillation)"

    def __call__(self, env_step: int, u: float | None = None) -> float:
        return 0.0


def shared_warmup(cfg: GuidanceConfig) -> int:
    """Env steps a fixed or linear schedule holds lambda_max: W under guidance.shared_warmup."""
    return cfg.warmup_steps if cfg.shared_warmup else 0


def shared_warmup_text(cfg: GuidanceConfig) -> str:
    return f", after a warmup of W = {cfg.warmup_steps} steps at lambda_max" \
        if cfg.shared_warmup else ""


class FixedLambda(Schedule):
    """lambda_t = lambda_fixed (lambda_max for the first `hold` steps: a shared warmup)."""

    mode = "fixed"

    def __init__(self, value: float, hold: int = 0, lambda_max: float = 0.0):
        self.value, self.hold, self.lambda_max = value, hold, lambda_max

    @classmethod
    def from_config(cls, cfg: GuidanceConfig, total_steps: int) -> "FixedLambda":
        return cls(cfg.lambda_fixed, shared_warmup(cfg), cfg.lambda_max)

    @classmethod
    def lambda_range(cls, cfg: GuidanceConfig) -> tuple[float, float]:
        if cfg.shared_warmup:
            return min(cfg.lambda_fixed, cfg.lambda_max), max(cfg.lambda_fixed, cfg.lambda_max)
        return cfg.lambda_fixed, cfg.lambda_fixed

    @classmethod
    def describe(cls, cfg: GuidanceConfig) -> str:
        return f"fixed at {cfg.lambda_fixed}{shared_warmup_text(cfg)}"

    def __call__(self, env_step: int, u: float | None = None) -> float:
        return self.lambda_max if env_step < self.hold else self.value


class LinearDecay(Schedule):
    """lambda_t = lambda_max (1 - t/T) + lambda_min t/T, clamped at t = T (lambda_max for the
    first `hold` steps: a shared warmup)."""

    mode, bounded = "linear", True

    def __init__(self, lambda_min: float, lambda_max: float, total_steps: int, hold: int = 0):
        self.lambda_min, self.lambda_max, self.total = lambda_min, lambda_max, total_steps
        self.hold = hold

    @classmethod
    def from_config(cls, cfg: GuidanceConfig, total_steps: int) -> "LinearDecay":
        return cls(cfg.lambda_min, cfg.lambda_max, total_steps, shared_warmup(cfg))

    @classmethod
    def describe(cls, cfg: GuidanceConfig) -> str:
        return (f"linear decay from {cfg.lambda_max} to {cfg.lambda_min} over the run"
                f"{shared_warmup_text(cfg)}")

    def __call__(self, env_step: int, u: float | None = None) -> float:
        if env_step < self.hold:
            return self.lambda_max
        frac = min(max(env_step / self.total, 0.0), 1.0)
        return self.lambda_max * (1.0 - frac) + self.lambda_min * frac


class WarmupCalibrated(Schedule):
    """lambda_max for the first W steps while u_t is collected; then `after_warmup(u)`."""

    needs_disagreement = bounded = calibrates = True

    def __init__(self, cfg: GuidanceConfig):
        self.cfg = cfg
        self.warmup_values: list[float] = []
        self.calibrated = False

    def __call__(self, env_step: int, u: float | None = None) -> float:
        if u is None:
            raise ValueError("this schedule needs the disagreement u_t")
        if not self.calibrated:
            if env_step < self.cfg.warmup_steps:
                self.warmup_values.append(float(u))
                return self.cfg.lambda_max
            self.calibrate(np.asarray(self.warmup_values, dtype=np.float64))
        return self.after_warmup(float(u))

    def calibrate(self, values: np.ndarray) -> None:
        raise NotImplementedError

    def after_warmup(self, u: float) -> float:
        raise NotImplementedError

    def state_dict(self) -> dict:
        return {"warmup_values": list(self.warmup_values), "calibrated": self.calibrated}

    def load_state_dict(self, state: dict) -> None:
        self.warmup_values = [float(v) for v in state["warmup_values"]]
        if state["calibrated"]:
            self.calibrate(np.asarray(self.warmup_values, dtype=np.float64))


def eq5(u: np.ndarray | float, u_lo: float, u_hi: float, cfg: GuidanceConfig) -> np.ndarray:
    """Paper Eq. 5 on each element of `u`: lambda_min + (lambda_max - lambda_min) times u's
    place in [u_lo, u_hi], clipped to [0, 1]; with u_hi <= u_lo, the place is 1 above u_hi."""
    u = np.asarray(u, dtype=np.float64)
    span = u_hi - u_lo
    scaled = (u - u_lo) / span if span > 0 else (u > u_hi).astype(np.float64)
    return cfg.lambda_min + (cfg.lambda_max - cfg.lambda_min) * np.clip(scaled, 0.0, 1.0)


class AdaptiveLambda(WarmupCalibrated):
    """Paper Eq. 5: lambda_min + (lambda_max - lambda_min) clip((u - u_lo)/(u_hi - u_lo), 0, 1)."""

    mode = "adaptive"
    u_lo = u_hi = float("nan")

    @classmethod
    def describe(cls, g: GuidanceConfig) -> str:
        return (f"adaptive (Eq. 5): lambda_t = {g.lambda_min} + ({g.lambda_max} - "
                f"{g.lambda_min}) clip((u_t - u_lo)/(u_hi - u_lo), 0, 1) after a warmup of "
                f"W = {g.warmup_steps} steps at lambda_max; u_lo, u_hi are the "
                f"P{g.low_percentile:g} and P{g.high_percentile:g} of the warmup's u_t")

    def calibrate(self, values: np.ndarray) -> None:
        if values.size == 0:
            raise ValueError("no disagreement values were collected during warmup")
        self.u_lo = float(np.percentile(values, self.cfg.low_percentile))
        self.u_hi = float(np.percentile(values, self.cfg.high_percentile))
        self.calibrated = True

    def after_warmup(self, u: float) -> float:
        return float(eq5(u, self.u_lo, self.u_hi, self.cfg))

    def calibration(self) -> dict[str, float]:
        return {"u_lo": self.u_lo, "u_hi": self.u_hi} if self.calibrated else {}


class PerRowLambda(AdaptiveLambda):
    """State-adaptive guidance: each minibatch row i gets lambda_i = Eq. 5 of its own
    disagreement u(h_i, a_i) under the current ensemble, with BA-GSAC's warmup and calibration
    (u_lo, u_hi from the warmup's u_t); lambda_max for every row until calibrated. lambda_t,
    Eq. 5 of the newest transition's u_t, is still computed, for the viewer and the logs."""

    mode, per_row = "per-row", True

    @classmethod
    def describe(cls, g: GuidanceConfig) -> str:
        return (f"per-row (Eq. 5 per minibatch row): lambda_i = {g.lambda_min} + ({g.lambda_max} - "
                f"{g.lambda_min}) clip((u(h_i, a_i) - u_lo)/(u_hi - u_lo), 0, 1) under the current "
                f"ensemble, after a warmup of W = {g.warmup_steps} steps at lambda_max; u_lo, u_hi "
                f"are the P{g.low_percentile:g} and P{g.high_percentile:g} of the warmup's u_t")

    def row_lambdas(self, u_rows: np.ndarray, calibration: dict[str, float]) -> np.ndarray:
        """lambda_i of each row (float32) from its disagreement, given the calibration
        (u_lo, u_hi; empty in the warmup: lambda_max for every row)."""
        if not calibration:
            return np.full(len(u_rows), self.cfg.lambda_max, dtype=np.float32)
        return eq5(u_rows, calibration["u_lo"], calibration["u_hi"], self.cfg).astype(np.float32)


class ThresholdLambda(WarmupCalibrated):
    """Ablation: lambda_max when u_t > tau (the warmup median), else lambda_min."""

    mode = "threshold"
    tau = float("nan")

    @classmethod
    def describe(cls, g: GuidanceConfig) -> str:
        return (f"threshold: lambda_max = {g.lambda_max} when u_t > tau (the median u_t of "
                f"the W = {g.warmup_steps} warmup steps), else lambda_min = {g.lambda_min}")

    def calibrate(self, values: np.ndarray) -> None:
        if values.size == 0:
            raise ValueError("no disagreement values were collected during warmup")
        self.tau = float(np.median(values))
        self.calibrated = True

    def after_warmup(self, u: float) -> float:
        return self.cfg.lambda_max if u > self.tau else self.cfg.lambda_min

    def calibration(self) -> dict[str, float]:
        return {"tau": self.tau} if self.calibrated else {}


def schedule_class(cfg: GuidanceConfig) -> type[Schedule]:
    """The schedule class of `cfg.mode`; ConfigError naming guidance.mode when there is none."""
    try:
        return SCHEDULES[cfg.mode]
    except KeyError:
        raise ConfigError(f"guidance.mode: must be one of {tuple(SCHEDULES)}, got {cfg.mode!r}") from None


def make_schedule(cfg: GuidanceConfig, total_steps: int) -> Schedule:
    """The schedule named by `cfg.mode`."""
    return schedule_class(cfg).from_config(cfg, total_steps)


def check(cfg: RunConfig) -> None:
    """ConfigError unless the run's guidance mode exists and the run has what it needs."""
    schedule = schedule_class(cfg.guidance)
    if schedule.needs_disagreement and not cfg.ensemble.enabled:
        raise ConfigError(f"ensemble.enabled: must be true for guidance.mode={schedule.mode}")
    if schedule.guides != cfg.sac.guided:
        raise ConfigError("guidance.mode: must be 'none' when sac.guided is false" if not cfg.sac.guided
                          else f"guidance.mode: must not be {schedule.mode!r} when sac.guided is true")
