"""lambda_t schedules: none, fixed, linear decay, adaptive (paper Eq. 5) and threshold.

A schedule is fed the env step t and (for the ensemble-driven ones) the disagreement u_t, and
returns lambda_t. Adaptive and threshold hold lambda_max through the warmup of W steps while
collecting u_t, then calibrate on those values.
"""

from __future__ import annotations

import numpy as np

from common.config import GuidanceConfig


class Schedule:
    """lambda_t as a function of the env step; `needs_disagreement` says whether u_t matters."""

    needs_disagreement = False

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
    def __call__(self, env_step: int, u: float | None = None) -> float:
        return 0.0


class FixedLambda(Schedule):
    def __init__(self, value: float):
        self.value = value

    def __call__(self, env_step: int, u: float | None = None) -> float:
        return self.value


class LinearDecay(Schedule):
    """lambda_t = lambda_max (1 - t/T) + lambda_min t/T, clamped at t = T."""

    def __init__(self, lambda_min: float, lambda_max: float, total_steps: int):
        self.lambda_min, self.lambda_max, self.total = lambda_min, lambda_max, total_steps

    def __call__(self, env_step: int, u: float | None = None) -> float:
        frac = min(max(env_step / self.total, 0.0), 1.0)
        return self.lambda_max * (1.0 - frac) + self.lambda_min * frac


class WarmupCalibrated(Schedule):
    """lambda_max for the first W steps while u_t is collected; then `after_warmup(u)`."""

    needs_disagreement = True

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


class AdaptiveLambda(WarmupCalibrated):
    """Paper Eq. 5: lambda_min + (lambda_max - lambda_min) clip((u - u_lo)/(u_hi - u_lo), 0, 1)."""

    u_lo = u_hi = float("nan")

    def calibrate(self, values: np.ndarray) -> None:
        if values.size == 0:
            raise ValueError("no disagreement values were collected during warmup")
        self.u_lo = float(np.percentile(values, self.cfg.low_percentile))
        self.u_hi = float(np.percentile(values, self.cfg.high_percentile))
        self.calibrated = True

    def after_warmup(self, u: float) -> float:
        span = self.u_hi - self.u_lo
        scaled = (u - self.u_lo) / span if span > 0 else float(u > self.u_hi)
        c = self.cfg
        return c.lambda_min + (c.lambda_max - c.lambda_min) * min(max(scaled, 0.0), 1.0)

    def calibration(self) -> dict[str, float]:
        return {"u_lo": self.u_lo, "u_hi": self.u_hi} if self.calibrated else {}


class ThresholdLambda(WarmupCalibrated):
    """Ablation: lambda_max when u_t > tau (the warmup median), else lambda_min."""

    tau = float("nan")

    def calibrate(self, values: np.ndarray) -> None:
        if values.size == 0:
            raise ValueError("no disagreement values were collected during warmup")
        self.tau = float(np.median(values))
        self.calibrated = True

    def after_warmup(self, u: float) -> float:
        return self.cfg.lambda_max if u > self.tau else self.cfg.lambda_min

    def calibration(self) -> dict[str, float]:
        return {"tau": self.tau} if self.calibrated else {}


def make_schedule(cfg: GuidanceConfig, total_steps: int) -> Schedule:
    """The schedule named by `cfg.mode`."""
    if cfg.mode == "none":
        return NoGuidance()
    if cfg.mode == "fixed":
        return FixedLambda(cfg.lambda_fixed)
    if cfg.mode == "linear":
        return LinearDecay(cfg.lambda_min, cfg.lambda_max, total_steps)
    if cfg.mode == "adaptive":
        return AdaptiveLambda(cfg)
    if cfg.mode == "threshold":
        return ThresholdLambda(cfg)
    raise ValueError(f"guidance.mode: unknown mode {cfg.mode!r}")
