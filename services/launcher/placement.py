"""Where the launcher's processes run: CPU affinity chosen by measuring throughput (Linux).

Two placements:
- `shared`: every process may run on every CPU (the kernel places them);
- `learner-alone`: the learner on the first CPU by itself, every other process on the rest.

Neither is right everywhere. On 2 cores, highway-fast-v0's env step is cheap and the update is
the critical path: a learner alone runs faster, because a shared learner waits runnable behind
short-lived wake-ups on its core (read from /proc/<pid>/schedstat) while the other core idles.
On highway-v0 the actors need more than one core, and a learner alone waits for data.

`cluster.placement=adaptive` (the default) therefore measures. Before the first update the
actors fill the replay on every CPU (shared). As updates begin it puts the learner alone, and
checks each `window_s` how much of it the learner spent waiting for data or lambda_t
(`starved_s`, from its progress). A window counts only the time the learner was not held
at an evaluation or checkpoint step (`held_s`): held, nothing moves in any placement, and a
window spent held would read as a learner that never waited, so it runs on until `window_s`
of it was not held. The rows the actors made while it was held then arrive at once, and the
learner, busy with them for a few seconds in any placement, reads as the bottleneck: so a
learner shared must be found saturated in `confirm` windows in a row before a probe. The
verdicts:
- learner-alone, waiting at most `starved_max`: the learner has a core to itself and uses all
  of it, so no placement can update faster: it stays;
- learner-alone, waiting longer: the actors' one CPU starves it: shared;
- shared, waiting longer than `starved_max`: the learner is not the bottleneck even with a core
  shared, so taking a core from the actors for it can only slow the run: it stays;
- shared, waiting at most `starved_max`: the learner is the bottleneck here and the actors
  are alone: both placements are probed, each for `window_s`, in the order shared,
  learner-alone, learner-alone, shared (a linear drift in the machine's speed cancels out);
  the faster is kept for `hold_s`, then checked again.
Every decision is kept for the run's summary, one per verdict (not one per window).

Probing only when the checks disagree matters: every window of a probe spent in the worse
placement is lost throughput (docs/performance.md has the figures).

A window's speed is the lesser of its env steps/s and its updates/s over `updates_per_step`:
actors may run up to `cluster.actor_lead` steps ahead of the learner, so while that lead
grows the env steps overstate what the run sustains, and while the learner works it off its
updates do; counted in env steps alone, a probe can read far more than the run holds.
"""

from __future__ import annotations

import os
import statistics
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from common.config import PLACEMENTS

ADAPTIVE, SHARED, LEARNER_ALONE = PLACEMENTS
LEARNER = "learner-0"
PROBE_ORDER = (SHARED, LEARNER_ALONE, LEARNER_ALONE, SHARED)


def cpu_sets(placement: str, names: list[str], cpus: list[int]) -> dict[str, set[int]]:
    """name -> the CPUs it may use under `placement` (a fixed one: shared or learner-alone)."""
    if placement == SHARED or len(cpus) < 2:
        return {name: set(cpus) for name in names}
    return {name: {cpus[0]} if name == LEARNER else set(cpus[1:]) for name in names}


def set_affinity(pid: int, cpus: set[int]) -> bool:
    """Put every thread of `pid` on `cpus` (threads it starts later inherit it); False when
    the process is gone."""
    try:
        threads = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return False
    for tid in threads:
        try:
            os.sched_setaffinity(int(tid), cpus)
        except OSError:  # the thread ended in between
            pass
    return True


Reading = tuple[float, int, int, float, float]  # (time, env steps, updates, starved s, held s)


@dataclass
class Window:
    """One window: `placement` from `opens_at` on (after settling), counted from the first
    reading at or after it until `window_s` of it was not held. `check`: a check of the
    learner's waits there, not a probe."""

    placement: str
    opens_at: float
    start: Reading | None = None
    check: bool = False


@dataclass
class AdaptivePlacement:
    """The decision logic of `adaptive`, fed with readings of the run's progress: what
    placement to run now. Pure: the caller applies it."""

    updates_per_step: float = 1.0
    warmup_s: float = 1.0
    window_s: float = 3.0
    settle_s: float = 0.5
    hold_s: float = 60.0
    starved_max: float = 0.05  # a learner waiting longer than this share of a window is starved
    confirm: int = 2  # saturated shared windows in a row that start a probe
    current: str = SHARED
    decisions: list[dict[str, Any]] = field(default_factory=list)
    _probe: list[tuple[str, float]] = field(default_factory=list)  # (placement, rate) measured
    _window: Window | None = None
    _hold_until: float | None = None  # None: waiting for updates to begin
    _saturated_shared: int = 0  # saturated shared check windows in a row

    def tick(self, now: float, env_steps: int, updates: int, starved_s: float = 0.0,
             held_s: float = 0.0) -> str:
        """The placement to run from `now` on; `starved_s`: the seconds the learner has waited
        for data or lambda_t so far, `held_s`: those it was held at an evaluation or checkpoint
        step."""
        reading = (now, env_steps, updates, starved_s, held_s)
        if self._hold_until is None:  # waiting for updates to begin
            if updates > 0:
                self._hold_until = now + self.warmup_s
                self.current = LEARNER_ALONE
            return self.current
        w = self._window
        if w is None:
            if now >= self._hold_until:
                self._window = Window(self.current, now, reading, check=True)
        elif w.start is None:
            if now >= w.opens_at:
                w.start = reading
        elif self.unheld_s(w.start, reading) >= self.window_s:
            if w.check:
                self._checked(now, (starved_s - w.start[3]) / self.unheld_s(w.start, reading),
                              reading)
            else:
                self._probe.append((w.placement, self.speed(w.start, reading)))
                if len(self._probe) < len(PROBE_ORDER):
                    self._open(reading, PROBE_ORDER[len(self._probe)])
                else:
                    self._decide(now)
        return self.current

    @staticmethod
    def unheld_s(start: Reading, end: Reading) -> float:
        """The seconds between two readings that the learner was not held."""
        return end[0] - start[0] - (end[4] - start[4])

    def speed(self, start: Reading, end: Reading) -> float:
        """Env steps/s the run sustained between two readings while not held (see the module
        docstring)."""
        return (min(end[1] - start[1], (end[2] - start[2]) / self.updates_per_step)
                / self.unheld_s(start, end))

    def _checked(self, now: float, starved: float, reading: Reading) -> None:
        """A check's verdict (see the module docstring): stay and check again, move to shared
        and check there, or probe both."""
        saturated = starved <= self.starved_max
        shared_saturated = saturated and self.current == SHARED
        self._saturated_shared = self._saturated_shared + 1 if shared_saturated else 0
        if self.current == LEARNER_ALONE:
            verdict = LEARNER_ALONE if saturated else SHARED
        elif saturated and self._saturated_shared < self.confirm:
            self._window = Window(SHARED, now, reading, check=True)  # once more, to confirm
            return
        else:
            verdict = "probe" if saturated else SHARED
        last = self.decisions[-1] if self.decisions else {}
        if last.get("checked") != self.current or last["chose"] != verdict:  # one per verdict
            self.decisions.append({"at_s": round(now, 1), "checked": self.current,
                                   "chose": verdict, "learner_starved": round(starved, 3)})
        self._window = None
        if verdict == "probe":
            self._saturated_shared = 0
            self._open(reading, PROBE_ORDER[0])
        else:
            self._hold_until = now + (self.settle_s if verdict != self.current else 0.0)
            self.current = verdict

    def _open(self, reading: Reading, placement: str) -> None:
        """Start a probe window; a change of placement first settles for `settle_s`."""
        if placement == self.current:
            self._window = Window(placement, reading[0], reading)
        else:
            self.current = placement
            self._window = Window(placement, reading[0] + self.settle_s)

    def _decide(self, now: float) -> None:
        rates = {p: statistics.mean(r for q, r in self._probe if q == p)
                 for p in (SHARED, LEARNER_ALONE)}
        self.current = max(rates, key=rates.__getitem__)
        self.decisions.append({"at_s": round(now, 1), "chose": self.current,
                               "env_steps_per_s": {p: round(r, 1) for p, r in rates.items()}})
        self._probe, self._window = [], None
        self._hold_until = now + self.hold_s


VERDICTS = {
    (LEARNER_ALONE, LEARNER_ALONE): "the learner is the bottleneck: it stays alone",
    (LEARNER_ALONE, SHARED): "the actors' one CPU starves it: shared",
    (SHARED, SHARED): "the actors are the bottleneck: it stays shared",
    (SHARED, "probe"): "the learner is the bottleneck here too: probing both",
}


def decision_line(d: Mapping[str, Any]) -> str:
    """One line for the launcher's output on a decision of AdaptivePlacement."""
    if "learner_starved" in d:
        return (f"placement: {d['checked']}, learner waiting {d['learner_starved']:.0%} "
                f"({VERDICTS[d['checked'], d['chose']]})")
    rates = d["env_steps_per_s"]
    return (f"placement: {d['chose']} ({rates[d['chose']]:.0f} env/s; shared "
            f"{rates[SHARED]:.0f}, learner-alone {rates[LEARNER_ALONE]:.0f})")


class Placer:
    """Applies `cluster.placement` to the launcher's processes from a thread of its own:
    fixed placements once per process, `adaptive` as AdaptivePlacement decides."""

    def __init__(self, placement: str, processes: Callable[[], Mapping[str, Any]],
                 progress: Callable[[], Mapping[str, Any]], say: Callable[[str], None],
                 cpus: list[int] | None = None, period_s: float = 0.5,
                 policy: AdaptivePlacement | None = None):
        self.placement, self.processes, self.progress, self.say = placement, processes, progress, say
        if cpus is None:  # no affinity calls (not Linux): nothing to place
            cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_setaffinity") else []
        self.cpus = cpus
        self.period_s = period_s
        self.policy = policy or AdaptivePlacement()
        self.applied: dict[str, tuple[int, str]] = {}  # name -> (pid, placement) last applied
        self.started = time.monotonic()
        self.seconds: dict[str, float] = {SHARED: 0.0, LEARNER_ALONE: 0.0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="placement", daemon=True)

    def start(self) -> None:
        """Start placing from a thread of its own (nothing to place on fewer than 2 CPUs)."""
        if len(self.cpus) >= 2:
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()

    def now_placement(self) -> str:
        """The placement to run now: the fixed one, or the adaptive policy's (saying each of
        its decisions)."""
        if self.placement != ADAPTIVE:
            return self.placement
        p = self.progress()
        now = time.monotonic() - self.started
        before = len(self.policy.decisions)
        chosen = self.policy.tick(now, int(p.get("env_step", 0)), int(p.get("updates", 0)),
                                  float(p.get("starved_s", 0.0)), float(p.get("held_s", 0.0)))
        if len(self.policy.decisions) > before:
            self.say(decision_line(self.policy.decisions[-1]))
        return chosen

    def apply(self, placement: str) -> None:
        """Put every process not yet under `placement` there."""
        procs = dict(self.processes())
        sets = cpu_sets(placement, list(procs), self.cpus)
        for name, proc in procs.items():
            if self.applied.get(name) != (proc.pid, placement) and set_affinity(proc.pid, sets[name]):
                self.applied[name] = (proc.pid, placement)

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self.period_s):
            placement = self.now_placement()
            self.apply(placement)
            now = time.monotonic()
            self.seconds[placement] = self.seconds.get(placement, 0.0) + now - last
            last = now

    def report(self) -> dict[str, Any]:
        """For the summary: the setting, the seconds spent in each placement, the decisions."""
        return {"setting": self.placement, "cpus": self.cpus,
                "seconds": {p: round(s, 1) for p, s in self.seconds.items()},
                "decisions": self.policy.decisions}
