"""CPU time and state of processes from /proc (Linux): the per-process CPU shares of a
cluster run, and whether a process is stopped (SIGSTOP) and so cannot act on a stop."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

_TICKS_PER_S = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _stat_fields(pid: int) -> list[str] | None:
    """The fields of /proc/<pid>/stat from field 3 on; None if it is gone (or not Linux)."""
    try:
        stat = open(f"/proc/{pid}/stat").read()
    except OSError:
        return None
    # the command name (field 2) may hold spaces: the fields we need follow its closing ')'
    return stat[stat.rindex(")") + 2:].split()


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of every thread of `pid`; None if it is gone (or not Linux)."""
    fields = _stat_fields(pid)
    if fields is None:
        return None
    utime, stime = int(fields[11]), int(fields[12])  # fields 14 and 15 of proc(5)
    return (utime + stime) / _TICKS_PER_S


def stopped(pid: int) -> bool:
    """Whether `pid` is stopped by a signal (state T): it acts on nothing until continued."""
    fields = _stat_fields(pid)
    return fields is not None and fields[0] == "T"


def usable_cpus() -> int:
    """CPUs this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


@dataclass
class CpuWindow:
    """CPU seconds each named process spent between `start()` and `stop()`, and its share.

    `processes` maps a name to anything with a `.pid` (a Popen), read at each snapshot: a
    process restarted inside the window (another pid) is left out of the report. A process's
    share is its CPU seconds over the window's wall seconds (1.0 = one full core); the shares
    of a run add up to at most `usable_cpus()`.
    """

    processes: dict
    started: dict[str, tuple[int, float]] = field(default_factory=dict)
    stopped: dict[str, tuple[int, float]] = field(default_factory=dict)
    wall: tuple[float, float] | None = None

    def _snapshot(self) -> dict[str, tuple[int, float]]:
        values = {name: (p.pid, cpu_seconds(p.pid)) for name, p in list(self.processes.items())}
        return {name: v for name, v in values.items() if v[1] is not None}

    def start(self) -> None:
        if not self.started:
            self.started = self._snapshot()
            self.wall = (time.monotonic(), 0.0)

    def stop(self) -> None:
        if self.started and not self.stopped:
            self.stopped = self._snapshot()
            self.wall = (self.wall[0], time.monotonic())

    def report(self) -> dict | None:
        """{"window_s", "cpus", "total_share", "processes": {name: {"cpu_s", "share"}}}."""
        if not self.stopped or self.wall is None:
            return None
        seconds = max(self.wall[1] - self.wall[0], 1e-9)
        processes = {}
        for name, (pid, cpu) in self.stopped.items():
            if name in self.started and self.started[name][0] == pid:
                used = cpu - self.started[name][1]
                processes[name] = {"cpu_s": round(used, 3), "share": round(used / seconds, 3)}
        return {"window_s": round(seconds, 3), "cpus": usable_cpus(),
                "total_share": round(sum(p["share"] for p in processes.values()), 3),
                "processes": processes}
