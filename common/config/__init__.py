"""Typed run configuration: one dataclass tree, method presets, validation.

Every tunable value of a run lives here exactly once. Services and the serial trainer all
build their components from a `RunConfig`; `validate()` names the offending field. What only
the env or the schedules know (the installed simulator, the schedule names) is checked where
they live, at start-up (common.run.cli).
"""

from common.config.fields import (
                                  PROCESS_LOCAL_FIELDS,
                                  config_differences,
                                  field_table,
                                  from_dict,
                                  from_saved,
                                  lookup,
                                  set_field,
                                  update_from_dict,
)
from common.config.presets import PRESETS, apply_level, env_short, preset
from common.config.schema import (
                                  ENSEMBLE_TARGETS,
                                  ENV_IDS,
                                  OCCLUSION_MODES,
                                  PLACEMENTS,
                                  POMDP_LEVELS,
                                  STRAIGHT_ENV_IDS,
                                  UPDATE_MODES,
                                  ClusterConfig,
                                  ConfigError,
                                  EnsembleConfig,
                                  EnvConfig,
                                  GuidanceConfig,
                                  PomdpConfig,
                                  RecurrentConfig,
                                  RunConfig,
                                  SACConfig,
                                  TrainConfig,
)

__all__ = ["PROCESS_LOCAL_FIELDS", "config_differences", "field_table", "from_dict", "from_saved", "lookup",
           "set_field", "update_from_dict", "PRESETS", "apply_level", "env_short", "preset",
           "ENSEMBLE_TARGETS", "ENV_IDS", "OCCLUSION_MODES", "PLACEMENTS", "POMDP_LEVELS", "STRAIGHT_ENV_IDS",
           "UPDATE_MODES", "ClusterConfig", "ConfigError", "EnsembleConfig", "EnvConfig",
           "GuidanceConfig", "PomdpConfig", "RecurrentConfig", "RunConfig", "SACConfig",
           "TrainConfig"]
