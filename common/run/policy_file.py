"""policy.pt: what a finished run leaves to act with. The control actor pi_c (the deployed
policy), the guiding actor pi_g and the distillation net D where the method has them, the
run's config and the code that trained it; read back with `torch.load(weights_only=True)`.

Written by the serial trainer and the learner service when a run ends, kept by the export.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from torch import nn

from common.config import RunConfig, from_saved
from common.run import checkpoint, provenance
from common.run.acting import ActingPolicy

FILENAME = "policy.pt"
FORMAT = 1


def modules_of(learner: Any) -> dict[str, nn.Module]:
    """The learner's acting networks and, for a guided method, D."""
    modules = dict(learner.policy_modules())
    if getattr(learner, "distill", None) is not None:
        modules["distill"] = learner.distill
    return modules


def save(run_dir: Path, learner: Any, cfg: RunConfig, env_steps: int) -> Path:
    """Write run_dir/policy.pt atomically (weights on the CPU) and return its path."""
    path = Path(run_dir) / FILENAME
    checkpoint.save(path, {
        "format": FORMAT, "config": json.dumps(cfg.to_dict()),
        "code": provenance.read(run_dir).get("code") or provenance.code(),
        "env_steps": env_steps, "updates": learner.updates,
        "modules": {name: {k: v.detach().cpu().clone() for k, v in m.state_dict().items()}
                    for name, m in modules_of(learner).items()}})
    return path


class PolicyFileError(ValueError):
    """A policy.pt that cannot be used; the message names the file and why."""


def load(path: Path) -> tuple[RunConfig, ActingPolicy, dict[str, Any]]:
    """The config, the actors (the control actor deterministic at eval) and the file's other
    fields (code, env_steps, updates, and D's weights under modules.distill)."""
    path = Path(path)
    if not path.is_file():
        raise PolicyFileError(f"{path}: no such policy file")
    try:
        saved = checkpoint.load(path)
        cfg, _ = from_saved(json.loads(saved["config"]))
        policy = ActingPolicy.fresh(cfg)
        for name, module in policy.modules().items():
            if module is not None:
                module.load_state_dict(saved["modules"][name])
                module.eval()
    except Exception as exc:  # torch and json raise many kinds for a damaged file
        raise PolicyFileError(f"{path}: not a readable policy file "
                              f"({type(exc).__name__}: {exc})"[:300]) from None
    return cfg, policy, saved
