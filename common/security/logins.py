"""A service's zenoh credentials: a JSON file of zenoh config settings (usrpwd user and
password, or TLS certificate paths) that only its owner can read, applied to its session."""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any

USRPWD = "transport/auth/usrpwd"


def write_private(path: Path, text: str) -> Path:
    """Write `text` to `path`, readable and writable by the owner only (mode 600)."""
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as out:
        out.write(text)
    os.chmod(path, 0o600)  # an existing file keeps its mode through O_CREAT
    return path


def generate(secrets_dir: Path, names: list[str]) -> tuple[Path, dict[str, Path]]:
    """Fresh random passwords for `names`: the router's dictionary file ("user:password"
    lines) and one credentials file per name; all mode 600 in a mode-700 directory."""
    secrets_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(secrets_dir, 0o700)
    passwords = {name: secrets.token_urlsafe(24) for name in names}
    dictionary = write_private(secrets_dir / "router-users.txt",
                               "".join(f"{n}:{p}\n" for n, p in passwords.items()))
    files = {n: write_private(secrets_dir / f"{n}.json", json.dumps(
        {f"{USRPWD}/user": n, f"{USRPWD}/password": p}) + "\n") for n, p in passwords.items()}
    return dictionary, files


def load(path: Path) -> dict[str, Any]:
    """The settings in a credentials file; SystemExit with one line when it is unusable."""
    try:
        settings = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise SystemExit(f"credentials: cannot read {path}: {exc}") from None
    if not isinstance(settings, dict):
        raise SystemExit(f"credentials: {path} is not a JSON object of zenoh config settings")
    return settings
