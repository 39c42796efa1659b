"""The start-up check of a run: its config's own fields, then what only the layers above
know (the schedule its guidance mode names, the installed simulator)."""

from __future__ import annotations

from common.algo import guidance
from common.config import RunConfig
from common.env.spec import check_installed


def check_run(cfg: RunConfig) -> RunConfig:
    """`cfg`, validated for a run on this machine; ConfigError names the first bad field."""
    cfg.validate()
    guidance.check(cfg)
    check_installed(cfg.env)
    return cfg
