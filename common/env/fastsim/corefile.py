"""Where the compiled core's source and module live, and the source hash a build must carry."""

from __future__ import annotations

import hashlib
import sysconfig
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "core.cpp"


def source_hash() -> str:
    """The hash of core.cpp that a current build of `_core` carries as SOURCE_HASH."""
    return hashlib.sha256(SOURCE.read_bytes()).hexdigest()[:16]


def module_path() -> Path:
    """The built extension: `_core` plus this interpreter's extension suffix."""
    return HERE / f"_core{sysconfig.get_config_var('EXT_SUFFIX')}"
