"""The launcher's children: started in their own sessions, restarted when they die (bounded
retries, exponential backoff), every restart recorded, and all of them stopped together."""

from __future__ import annotations

import os
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

MAX_RESTARTS = 3  # per process
BACKOFF_S = 1.0  # the k-th restart of a process waits BACKOFF_S * 2**k


@dataclass
class Child:
    argv: list[str]
    proc: subprocess.Popen
    restarts: int = 0
    due: float | None = None  # when a pending restart may happen


@dataclass
class Supervisor:
    """Runs named processes with logs under `log_dir`; `restartable(name)` says which may be
    brought back when they die."""

    log_dir: Path
    restartable: Callable[[str], bool]
    children: dict[str, Child] = field(default_factory=dict)
    history: list[dict] = field(default_factory=list)  # every restart: name, exit code, when

    def start(self, name: str, argv: list[str], append: bool = False) -> None:
        """Start `name`; its log is new, or continued (`append`, for a resumed run)."""
        self.children[name] = Child(argv, self._spawn(name, argv, "a" if append else "w"))

    def _spawn(self, name: str, argv: list[str], mode: str) -> subprocess.Popen:
        log = (self.log_dir / f"{name}.log").open(mode)
        return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True)

    @property
    def procs(self) -> dict[str, subprocess.Popen]:
        return {name: child.proc for name, child in self.children.items()}

    def revive(self, say: Callable[[str], None]) -> list[str]:
        """Restart failed (non-zero exit) restartable children whose backoff has passed; returns
        the names of the failed ones that will not come back (out of retries, not restartable)."""
        lost = []
        now = time.monotonic()
        for name, child in self.children.items():
            code = child.proc.poll()
            if code is None or code == 0:  # running, or finished its part of the run
                continue
            if not self.restartable(name) or child.restarts >= MAX_RESTARTS:
                lost.append(name)
                continue
            if child.due is None:
                child.due = now + BACKOFF_S * 2 ** child.restarts
                say(f"{name} exited with code {code}; restarting in {child.due - now:.0f} s "
                    f"(restart {child.restarts + 1} of {MAX_RESTARTS}; log {self.log_dir / name}.log)")
            elif now >= child.due:
                child.restarts += 1
                child.due = None
                self.history.append({"process": name, "exit_code": code,
                                     "at": time.strftime("%Y-%m-%dT%H:%M:%S")})
                with (self.log_dir / f"{name}.log").open("a") as log:
                    log.write(f"\n--- restarted by the launcher (exit code {code}) ---\n")
                child.proc = self._spawn(name, child.argv, "a")
        return lost


def wait_all(procs, timeout: float) -> None:
    """Wait for every process, `timeout` seconds in all."""
    deadline = time.monotonic() + timeout
    for proc in procs:
        try:
            proc.wait(timeout=max(deadline - time.monotonic(), 0.01))
        except subprocess.TimeoutExpired:
            pass
