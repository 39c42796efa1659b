"""The transition columns, once: the learner's replay and the wire's transition schema are
both derived from this list.

Each column has a width (a name from `common.env.spec.Dims`, or none for a scalar), a dtype on
the wire, the bound its values must lie in (a name the receiver resolves, see
common.bus.bounds.ValueBounds), which runs carry it (`CARRIERS`: the privileged state only
guided methods, ...), and whether replay stores it (some columns are bookkeeping for the
receiver only).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from common.config import RunConfig
from common.env.spec import Dims, dims

# which runs carry a column
CARRIERS: dict[str, Callable[[RunConfig], bool]] = {
    "every": lambda cfg: True,
    "guided": lambda cfg: cfg.sac.guided,  # the privileged state: absent for vanilla SAC
    "recurrent": lambda cfg: cfg.recurrent.enabled,  # what GRU-SAC reads besides o_t
    "blackout": lambda cfg: cfg.pomdp.occlusion_mode == "blackout",
    # which env of its actor a row is from: GRU-SAC's streams, blind spells' onsets
    "per_env": lambda cfg: cfg.recurrent.enabled or cfg.pomdp.occlusion_mode == "blackout",
}


@dataclass(frozen=True)
class Column:
    name: str
    width: str | None  # "state", "history", "action" (a field of Dims) or None: one value a row
    dtype: str  # numpy dtype string on the wire
    bound: str  # the name of its value bound
    carried_by: str = "every"  # a key of CARRIERS
    in_replay: bool = True


COLUMNS = (
    Column("history", "history", "<f4", "observation"),
    Column("action", "action", "<f4", "action"),
    Column("reward", None, "<f4", "reward"),
    Column("terminal", None, "<f4", "flag"),
    Column("next_history", "history", "<f4", "observation"),
    Column("policy_version", None, "<i8", "count", in_replay=False),  # and <= the learner's updates
    Column("guided_step", None, "|u1", "flag", in_replay=False),  # 1: the guiding actor acted
    Column("state", "state", "<f4", "state", "guided"),
    Column("next_state", "state", "<f4", "state", "guided"),
    Column("prev_action", "action", "<f4", "action", "recurrent"),  # a_{t-1}; 0 at a start
    Column("prev_reward", None, "<f4", "reward", "recurrent"),  # r_{t-1}; 0 at a start
    Column("first", None, "|u1", "flag", "recurrent"),  # 1: the episode's first step
    Column("env_index", None, "|u1", "env_index", "per_env", in_replay=False),
    Column("blind", None, "|u1", "flag", "blackout", in_replay=False),  # o_t in a blind spell
)


def columns(cfg: RunConfig) -> tuple[Column, ...]:
    """The columns a run's transitions carry (CARRIERS: no state columns unless the method is
    guided, no recurrent ones unless it is recurrent, ...)."""
    return tuple(c for c in COLUMNS if CARRIERS[c.carried_by](cfg))


def row_shape(column: Column, widths: Dims) -> tuple[int, ...]:
    """The shape of one row of `column`."""
    return () if column.width is None else (getattr(widths, column.width),)


def replay_columns(cfg: RunConfig) -> dict[str, tuple[int, ...]]:
    """The replay's columns and their row shapes."""
    widths = dims(cfg)
    return {c.name: row_shape(c, widths) for c in columns(cfg) if c.in_replay}
