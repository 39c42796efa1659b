"""The local cluster's bus security: fresh random credentials for each principal of the run
(mode 600 under runs/<id>/secrets/), and the router flags that admit only them, each to its
own part of the run (common/security/access.py)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from common.bus.keys import Keys
from common.config import RunConfig
from common.security import logins
from common.security.access import access_control, principals

SECRETS = "secrets"


@dataclass
class BusSecurity:
    """What the router and each process of a run are started with."""

    router_flags: list[str] = field(default_factory=list)
    credentials: dict[str, Path] = field(default_factory=dict)  # principal -> its file only

    def flags(self, name: str) -> list[str]:
        """The flags that give process `name` its own credentials (none on an open router)."""
        path = self.credentials.get(name)
        return ["--credentials", str(path)] if path else []

    def settings(self, name: str) -> dict | None:
        path = self.credentials.get(name)
        return logins.load(path) if path else None


def prepare(run_dir: Path, cfg: RunConfig) -> BusSecurity:
    """New credentials and access rules for this start of the run (none if cluster.secure is
    false: an open router, for debugging)."""
    if not cfg.cluster.secure:
        return BusSecurity()
    names = principals(cfg)
    dictionary, files = logins.generate(run_dir / SECRETS, names)
    rules = run_dir / "access-control.json"
    rules.write_text(json.dumps(access_control(Keys(cfg.run_id), names), indent=1) + "\n")
    return BusSecurity(["--users", str(dictionary), "--access-control", str(rules)], files)


def saved(run_dir: Path, name: str) -> dict | None:
    """The settings of `name`'s credentials in a run directory (None: the run has none)."""
    path = run_dir / SECRETS / f"{name}.json"
    return logins.load(path) if path.exists() else None
