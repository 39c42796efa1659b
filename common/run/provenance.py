"""provenance.json: which code, libraries and machine made a run, and how it ran.

Written when a run starts (serial trainer, `make up`'s launcher); a resume appends what it ran
on to `resumes`, so a run continued on other code says so. Runs made before this file existed
have none: readers show their code as unknown (`code_label`).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from importlib import metadata
from pathlib import Path
from typing import Any

FILENAME = "provenance.json"
# the distributions whose versions decide a run's numbers (import name: distribution name)
PACKAGES = {"torch": "torch", "highway_env": "highway-env", "gymnasium": "gymnasium",
            "zenoh": "eclipse-zenoh", "numpy": "numpy"}
MODES = ("serial", "cluster")
UNKNOWN = "unknown"
SOURCE_ROOT = Path(__file__).resolve().parents[2]  # the checkout this code runs from


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(SOURCE_ROOT), *args], capture_output=True,
                              text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip()


def code() -> dict[str, Any]:
    """The checkout's commit and whether tracked files differ from it (None: not a checkout)."""
    commit = _git("rev-parse", "HEAD")
    if not commit:
        return {"commit": None, "dirty": None}
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def versions() -> dict[str, str | None]:
    """Python's version and each of PACKAGES' (None where one is not installed)."""
    found: dict[str, str | None] = {"python": platform.python_version()}
    for name, dist in PACKAGES.items():
        try:
            found[name] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or UNKNOWN


def machine() -> dict[str, Any]:
    """The CPU model, the CPUs this process may use, the OS, the architecture and numpy's
    disabled SIMD features (NPY_DISABLE_CPU_FEATURES, which the Makefile sets on AVX-512)."""
    return {"cpu": _cpu_model(), "cpus": len(os.sched_getaffinity(0)),
            "system": platform.system(), "arch": platform.machine(),
            "numpy_disabled_features": os.environ.get("NPY_DISABLE_CPU_FEATURES", "")}


def current(mode: str) -> dict[str, Any]:
    """Everything provenance.json holds about this process, for a run in `mode`."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    return {"mode": mode, "code": code(), "versions": versions(), "machine": machine(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def record(run_dir: Path, mode: str, resume: bool) -> dict[str, Any]:
    """Write `run_dir/provenance.json` for a fresh start, or append to its `resumes`."""
    path = Path(run_dir) / FILENAME
    now = current(mode)
    saved = read(run_dir) if resume else {}
    if saved:
        saved.setdefault("resumes", []).append({k: now[k] for k in ("code", "versions",
                                                                    "machine", "started")})
        now = saved
    path.write_text(json.dumps(now, indent=2) + "\n")
    return now


def read(run_dir: Path) -> dict[str, Any]:
    """A run's provenance.json; {} when it has none (an older run) or it cannot be read."""
    try:
        value = json.loads((Path(run_dir) / FILENAME).read_text())
    except (OSError, ValueError):
        return {}
    return value if isinstance(value, dict) else {}


def _label(part: dict[str, Any]) -> str:
    commit = (part.get("code") or {}).get("commit")
    if not commit:
        return UNKNOWN
    return commit[:7] + ("+dirty" if part["code"].get("dirty") else "")


def code_label(provenance: dict[str, Any]) -> str:
    """The short commit a run was made by (`+dirty` when the tree differed, `a>b` when resumed
    on other code), or `unknown`."""
    labels = [_label(provenance)] + [_label(r) for r in provenance.get("resumes", [])]
    return ">".join(dict.fromkeys(labels)) if provenance else UNKNOWN
