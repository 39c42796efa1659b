"""cluster.placement: the adaptive choice between shared and learner-alone, and the affinity it
puts on real processes."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import pytest

from common.config import ConfigError, preset
from services.launcher.placement import (
    LEARNER_ALONE,
    SHARED,
    AdaptivePlacement,
    Placer,
    cpu_sets,
    decision_line,
    set_affinity,
)


@dataclass
class SimulatedRun:
    """A run's counters under placements: the actors produce env steps at produce[p] (paused
    while `lead` steps ahead of the learner), the learner updates at most learn[p] a second
    and counts the time it had nothing to update as starved; through each of `holds` it does
    nothing and counts the time as held."""

    produce: dict[str, float]
    learn: dict[str, float]
    lead: float = 256.0
    holds: tuple[tuple[float, float], ...] = ()  # (from, to): held at an evaluation step
    clock: float = 0.0
    held_rows: float = 0.0  # made while held, up to `lead`: they arrive as the hold ends
    env_steps: float = 0.0
    updates: float = 0.0
    starved_s: float = 0.0
    held_s: float = 0.0

    def advance(self, placement: str, dt: float) -> None:
        self.clock += dt
        if any(start < self.clock <= end for start, end in self.holds):
            self.held_s += dt  # the learner does nothing, in any placement
            self.held_rows = min(self.held_rows + self.produce[placement] * dt, self.lead)
            return
        self.env_steps, self.held_rows = self.env_steps + self.held_rows, 0.0
        room = max(self.lead - (self.env_steps - self.updates), 0.0)
        self.env_steps += min(self.produce[placement] * dt, room + self.learn[placement] * dt)
        can = self.learn[placement] * dt
        done = min(self.updates + can, self.env_steps) - self.updates
        self.updates += done
        self.starved_s += dt * (1.0 - done / can)


def drive(policy: AdaptivePlacement, run: SimulatedRun, until: float, start: float = 0.0,
          dt: float = 0.25) -> list[str]:
    """Feed `policy` the run's readings every `dt` s from `start` to `until`; the placements
    it ran, one per reading."""
    ran, now = [], start
    while now < until:
        current = policy.tick(now, int(run.env_steps), int(run.updates), run.starved_s,
                              run.held_s)
        ran.append(current)
        run.advance(current, dt)
        now += dt
    return ran


def stretches(ran: list[str]) -> list[str]:
    """The placements in the order they ran, each stretch once."""
    return [p for i, p in enumerate(ran) if i == 0 or ran[i - 1] != p]


def probes(policy: AdaptivePlacement) -> list[dict]:
    return [d for d in policy.decisions if "env_steps_per_s" in d]


def test_a_saturated_learner_stays_alone_and_shared_is_never_probed():
    """The learner alone updates 200/s with the actors able to give 300: it never waits, so
    no placement can be faster, and the policy only keeps reading."""
    policy = AdaptivePlacement(warmup_s=2.0, window_s=3.0, settle_s=0.5)
    run = SimulatedRun(produce={SHARED: 300.0, LEARNER_ALONE: 300.0},
                       learn={SHARED: 150.0, LEARNER_ALONE: 200.0})
    ran = drive(policy, run, until=200.0)
    assert run.updates > 0 and stretches(ran) == [SHARED, LEARNER_ALONE]  # shared until updates
    assert not probes(policy)
    [verdict] = policy.decisions  # one line for the verdict, not one per window
    assert (verdict["checked"], verdict["chose"]) == (LEARNER_ALONE, LEARNER_ALONE)
    assert verdict["learner_starved"] <= policy.starved_max


def test_a_learner_starved_in_both_placements_runs_shared_and_nothing_is_probed():
    """highway-v0: the actors make 120 steps/s on one CPU and 200 on two, and the learner,
    faster than both, waits in either placement. Taking a core from the actors can only slow
    the run, so the policy moves to shared and stays, with no probe's learner-alone windows."""
    policy = AdaptivePlacement(warmup_s=1.0, window_s=3.0, settle_s=0.5)
    run = SimulatedRun(produce={SHARED: 200.0, LEARNER_ALONE: 120.0},
                       learn={SHARED: 300.0, LEARNER_ALONE: 400.0})
    ran = drive(policy, run, until=300.0)
    assert stretches(ran) == [SHARED, LEARNER_ALONE, SHARED] and not probes(policy)
    assert ran.count(LEARNER_ALONE) * 0.25 <= 5.0  # warmup, one check window, one reading
    assert [(d["checked"], d["chose"]) for d in policy.decisions] == [
        (LEARNER_ALONE, SHARED), (SHARED, SHARED)]
    assert all(d["learner_starved"] > 0.3 for d in policy.decisions)


def test_time_held_at_an_evaluation_step_is_not_taken_for_a_saturated_learner():
    """highway-v0 shared, the learner waiting a third of the time, is held for 8 s at an
    evaluation step and 8 s at a checkpoint: it waits for neither data nor lambda_t then, and
    as each hold ends the 512 rows the actors made meanwhile arrive at once and keep it busy
    for 5 s. Counted in wall time the held windows read as a learner that never waits, and so
    does the first window of each catch-up: either would start a probe's learner-alone
    windows at 120 env steps/s."""
    policy = AdaptivePlacement(warmup_s=1.0, window_s=3.0, settle_s=0.5, hold_s=60.0)
    run = SimulatedRun(produce={SHARED: 200.0, LEARNER_ALONE: 120.0},
                       learn={SHARED: 300.0, LEARNER_ALONE: 400.0}, lead=512.0,
                       holds=((30.0, 38.0), (80.25, 88.25)))
    ran = drive(policy, run, until=150.0)
    assert run.held_s == pytest.approx(16.0) and not probes(policy)
    assert stretches(ran) == [SHARED, LEARNER_ALONE, SHARED]
    assert all(d["learner_starved"] > 0.3 for d in policy.decisions)


def test_checks_that_disagree_probe_keep_the_faster_and_probe_again():
    """The learner alone waits for actors that make 140 steps/s on one CPU, while shared it is
    the bottleneck at 200/s: the policy probes both, keeps shared for hold_s, probes again,
    and once the learner alone is the faster and saturated it stops probing."""
    policy = AdaptivePlacement(warmup_s=2.0, window_s=4.0, settle_s=1.0, hold_s=60.0)
    run = SimulatedRun(produce={SHARED: 300.0, LEARNER_ALONE: 140.0},
                       learn={SHARED: 200.0, LEARNER_ALONE: 300.0})
    ran = drive(policy, run, until=40.0)
    alone, shared = policy.decisions[:2]
    assert (alone["checked"], alone["chose"]) == (LEARNER_ALONE, SHARED)
    assert alone["learner_starved"] > 0.4
    assert (shared["checked"], shared["chose"]) == (SHARED, "probe")
    assert shared["learner_starved"] <= policy.starved_max
    [decision] = probes(policy)
    assert decision["chose"] == SHARED
    assert decision["env_steps_per_s"][SHARED] == pytest.approx(200.0, rel=0.05)
    assert decision["env_steps_per_s"][LEARNER_ALONE] == pytest.approx(140.0, rel=0.05)
    assert ran[-1] == SHARED
    # updates begin, the learner alone is found starved, shared is checked, then the probe
    # ran shared (on from the check), learner-alone twice, shared, each in one stretch
    assert stretches(ran) == [SHARED, LEARNER_ALONE, SHARED, LEARNER_ALONE, SHARED]
    # the machine changes: the next check, hold_s later, finds the learner saturated shared,
    # the probe finds learner-alone faster and saturated, and no probe follows it
    run.produce, run.learn = {SHARED: 300.0, LEARNER_ALONE: 300.0}, {SHARED: 150.0, LEARNER_ALONE: 200.0}
    ran = drive(policy, run, until=300.0, start=40.0)
    assert [d["chose"] for d in probes(policy)] == [SHARED, LEARNER_ALONE]
    assert probes(policy)[1]["at_s"] - probes(policy)[0]["at_s"] >= 60.0
    last = policy.decisions[-1]
    assert (last["checked"], last["chose"]) == (LEARNER_ALONE, LEARNER_ALONE)
    assert ran[-1] == LEARNER_ALONE and len(probes(policy)) == 2


def test_a_growing_actor_lead_is_not_taken_for_speed():
    """Shared: the learner is the bottleneck (150/s) while the actors could go 250/s, so their
    lead over it grows in the first window; learner-alone sustains 180/s. Counted in env steps
    alone, the first window would read ~235/s and choose shared."""
    policy = AdaptivePlacement(warmup_s=0.0, window_s=3.0, settle_s=0.5)
    run = SimulatedRun(produce={SHARED: 250.0, LEARNER_ALONE: 180.0},
                       learn={SHARED: 150.0, LEARNER_ALONE: 400.0})
    drive(policy, run, until=30.0)
    [decision] = probes(policy)
    assert decision["chose"] == LEARNER_ALONE
    assert decision["env_steps_per_s"][SHARED] == pytest.approx(150.0, rel=0.05)


def probe_readings(policy: AdaptivePlacement, now: float, steps_per_s: Callable[[str, float, float], float],
                   dt: float) -> None:
    """Tick `policy` every `dt` s from `now` until its first probe decision; the run makes
    steps_per_s(placement, seconds in it, now) env steps/s, one update each, and the learner waits
    half the time alone and never shared (so checks disagree and both are probed)."""
    steps = starved = 0.0
    since_change, last = 0.0, None
    while not probes(policy):
        current = policy.tick(now, int(steps), int(steps), starved_s=starved)
        since_change = 0.0 if current != last else since_change + dt
        last = current
        steps += steps_per_s(current, since_change, now) * dt
        starved += dt / 2 if current == LEARNER_ALONE else 0.0
        now += dt


def test_adaptive_waits_for_updates_and_leaves_settling_time_out():
    policy = AdaptivePlacement(warmup_s=3.0, window_s=4.0, settle_s=1.0)
    for t in range(10):  # no updates yet: the actors may use every CPU
        assert policy.tick(float(t), env_steps=100 * t, updates=0) == SHARED
    assert policy.tick(10.0, 1000, 1) == LEARNER_ALONE and policy._window is None
    assert policy.tick(12.0, 1200, 200) == LEARNER_ALONE and policy._window is None  # warming up
    # learner-alone's first second after each change (settling) is a stall: it must not
    # count against it
    probe_readings(policy, 13.0, lambda p, since, now: 0.0 if p == LEARNER_ALONE and since < 1.0
                   else 100.0, dt=0.25)
    assert probes(policy)[0]["env_steps_per_s"][LEARNER_ALONE] == pytest.approx(100.0, rel=0.1)


def test_probe_order_cancels_a_linear_drift():
    """Both placements equally fast while the machine slows down steadily: ABBA measures them
    (almost) alike, where AB would favour the first."""
    policy = AdaptivePlacement(warmup_s=0.0, window_s=4.0, settle_s=0.0)
    policy.tick(0.0, 0, 1)  # updates begin
    probe_readings(policy, 0.1, lambda p, since, now: 300.0 - 5.0 * now, dt=0.1)
    r = probes(policy)[0]["env_steps_per_s"]
    assert abs(r[SHARED] - r[LEARNER_ALONE]) / r[SHARED] < 0.02


def test_each_decision_is_said_in_one_line():
    assert decision_line({"at_s": 20.0, "checked": LEARNER_ALONE, "chose": LEARNER_ALONE,
                          "learner_starved": 0.012}) == (
        "placement: learner-alone, learner waiting 1% (the learner is the bottleneck: it stays "
        "alone)")
    assert decision_line({"at_s": 20.0, "checked": LEARNER_ALONE, "chose": SHARED,
                          "learner_starved": 0.3}) == (
        "placement: learner-alone, learner waiting 30% (the actors' one CPU starves it: shared)")
    assert "shared, learner waiting 25% (the actors are the bottleneck: it stays shared)" in \
        decision_line({"at_s": 24.0, "checked": SHARED, "chose": SHARED, "learner_starved": 0.25})
    assert "shared, learner waiting 2% (the learner is the bottleneck here too: probing both)" in \
        decision_line({"at_s": 24.0, "checked": SHARED, "chose": "probe", "learner_starved": 0.02})
    assert decision_line({"at_s": 34.0, "chose": SHARED, "env_steps_per_s": {
        SHARED: 128.4, LEARNER_ALONE: 112.0}}) == (
        "placement: shared (128 env/s; shared 128, learner-alone 112)")


def test_cpu_sets():
    names = ["router", "learner-0", "ensemble-0", "actor-0"]
    assert cpu_sets(SHARED, names, [0, 1]) == {n: {0, 1} for n in names}
    alone = cpu_sets(LEARNER_ALONE, names, [0, 1, 2])
    assert alone["learner-0"] == {0} and all(alone[n] == {1, 2} for n in names if n != "learner-0")
    assert cpu_sets(LEARNER_ALONE, names, [3]) == {n: {3} for n in names}  # one CPU: nothing to split


def test_placement_is_validated():
    cfg = preset("bagsac")
    cfg.cluster.placement = "learner-first"
    with pytest.raises(ConfigError, match="cluster.placement"):
        cfg.validate()


def allowed_cpus(pid: int) -> list[set[int]]:
    """The CPUs each thread of `pid` may run on."""
    return [os.sched_getaffinity(int(tid)) for tid in os.listdir(f"/proc/{pid}/task")]


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs Linux and two CPUs")
def test_placer_pins_every_thread_of_real_processes():
    cpus = sorted(os.sched_getaffinity(0))[:2]
    code = "import threading, time; threading.Thread(target=time.sleep, args=(60,)).start(); time.sleep(60)"
    procs = {name: subprocess.Popen([sys.executable, "-c", code]) for name in ("learner-0", "actor-0")}
    try:
        deadline = time.monotonic() + 30.0
        for proc in procs.values():  # both threads up
            while len(os.listdir(f"/proc/{proc.pid}/task")) < 2 and time.monotonic() < deadline:
                time.sleep(0.01)
        placer = Placer(LEARNER_ALONE, lambda: procs, lambda: {}, print, cpus=cpus)
        placer.apply(placer.now_placement())
        assert allowed_cpus(procs["learner-0"].pid) == [{cpus[0]}] * 2
        assert allowed_cpus(procs["actor-0"].pid) == [{cpus[1]}] * 2
        placer.apply(SHARED)
        assert all(s == set(cpus) for p in procs.values() for s in allowed_cpus(p.pid))
    finally:
        for proc in procs.values():
            proc.kill()
            proc.wait()
    assert not set_affinity(procs["learner-0"].pid, {cpus[0]})  # gone: False, no error
