"""A run's message schemas and the value bounds they check, from its config alone: what a
process that reads no weights needs, without building (or importing) the networks. The
launcher watches the run through these."""

from __future__ import annotations

from common.algo.guidance import schedule_class
from common.bus import wire
from common.bus.bounds import ValueBounds
from common.config import RunConfig
from common.env.limits import observation_bound, reward_range, state_bound


def value_bounds(cfg: RunConfig) -> ValueBounds:
    """The limits of a run's message values, from its env and its schedule."""
    return ValueBounds(observation=observation_bound(cfg.env, cfg.pomdp), state=state_bound(cfg.env),
                       reward=reward_range(cfg.env),
                       lam=schedule_class(cfg.guidance).lambda_range(cfg.guidance),
                       env_index=(0.0, float(cfg.cluster.envs_per_actor - 1)))


def schemas_without_weights(cfg: RunConfig) -> wire.Schemas:
    """Every schema of a run, the weights' array shapes left empty: for a process that never
    reads weights (services.context.run_schemas has them all)."""
    return wire.Schemas(cfg, {}, value_bounds(cfg), {})
