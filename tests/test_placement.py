"""cluster.placement: the adaptive choice between shared and learner-alone, and the affinity it
puts on real processes."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass

import pytest

from common.config import ConfigError, preset
from services.cluster.placement import (LEARNER_ALONE, SHARED, AdaptivePlacement, Placer,
                                        cpu_sets, decision_line, set_affinity)


@dataclass
class SimulatedRun:
    """A run's counters under placements: the actors produce env steps at produce[p] (paused
    while `lead` steps ahead of the learner), the learner updates at most learn[p] a second
    and counts the time it had nothing to update as starved."""

    produce: dict[str, float]
    learn: dict[str, float]
    lead: float = 256.0
    env_steps: float = 0.0
    updates: float = 0.0
    starved_s: float = 0.0

    def advance(self, placement: str, dt: float) -> None:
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
        current = policy.tick(now, int(run.env_steps), int(run.updates), run.starved_s)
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
    assert verdict["chose"] == LEARNER_ALONE and verdict["learner_starved"] <= policy.starved_max


def test_a_starved_learner_probes_keeps_the_faster_and_probes_again():
    """The learner alone waits for actors that make 140 steps/s on one CPU: the policy probes,
    keeps shared (200/s) for hold_s, probes again, and once the learner alone is the faster
    and saturated it stops probing."""
    policy = AdaptivePlacement(warmup_s=2.0, window_s=4.0, settle_s=1.0, hold_s=60.0)
    run = SimulatedRun(produce={SHARED: 300.0, LEARNER_ALONE: 140.0},
                       learn={SHARED: 200.0, LEARNER_ALONE: 300.0})
    ran = drive(policy, run, until=40.0)
    assert policy.decisions[0]["chose"] == "probe" and policy.decisions[0]["learner_starved"] > 0.4
    [decision] = probes(policy)
    assert decision["chose"] == SHARED
    assert decision["env_steps_per_s"][SHARED] == pytest.approx(200.0, rel=0.05)
    assert decision["env_steps_per_s"][LEARNER_ALONE] == pytest.approx(140.0, rel=0.05)
    assert ran[-1] == SHARED
    # updates begin, the learner alone is found starved, then the probe ran shared,
    # learner-alone twice, shared, each in one stretch
    assert stretches(ran) == [SHARED, LEARNER_ALONE, SHARED, LEARNER_ALONE, SHARED]
    # the machine changes: the next probe, hold_s later, finds learner-alone faster and
    # saturated, and no probe follows it
    run.produce, run.learn = {SHARED: 300.0, LEARNER_ALONE: 300.0}, {SHARED: 150.0, LEARNER_ALONE: 200.0}
    ran = drive(policy, run, until=300.0, start=40.0)
    assert [d["chose"] for d in probes(policy)] == [SHARED, LEARNER_ALONE]
    assert probes(policy)[1]["at_s"] - probes(policy)[0]["at_s"] >= 60.0
    assert policy.decisions[-1]["chose"] == LEARNER_ALONE and "learner_starved" in policy.decisions[-1]
    assert ran[-1] == LEARNER_ALONE and len(probes(policy)) == 2


def test_a_growing_actor_lead_is_not_taken_for_speed():
    """Shared: the learner is the bottleneck (150/s) while the actors could go 250/s, so their
    lead over it grows in the first window; learner-alone sustains 180/s. Counted in env steps
    alone, the first window would read ~235/s and choose shared."""
    policy = AdaptivePlacement(warmup_s=0.0, window_s=3.0, settle_s=0.5)
    run = SimulatedRun(produce={SHARED: 250.0, LEARNER_ALONE: 180.0},
                       learn={SHARED: 150.0, LEARNER_ALONE: 400.0})
    drive(policy, run, until=25.0)
    [decision] = probes(policy)
    assert decision["chose"] == LEARNER_ALONE
    assert decision["env_steps_per_s"][SHARED] == pytest.approx(150.0, rel=0.05)


def test_adaptive_waits_for_updates_and_leaves_settling_time_out():
    policy = AdaptivePlacement(warmup_s=3.0, window_s=4.0, settle_s=1.0)
    for t in range(10):  # no updates yet: the actors may use every CPU
        assert policy.tick(float(t), env_steps=100 * t, updates=0) == SHARED
    assert policy.tick(10.0, 1000, 1) == LEARNER_ALONE and policy._window is None
    assert policy.tick(12.0, 1200, 200) == LEARNER_ALONE and policy._window is None  # warming up
    # the learner waits half the time, so both are probed; learner-alone's first second
    # (settling) is a stall: it must not count against it
    steps, now = 1300.0, 13.0
    since_change, last = 0.0, None
    while not probes(policy):
        current = policy.tick(now, int(steps), int(steps) - 1000, starved_s=now / 2)
        since_change = 0.0 if current != last else since_change + 0.25
        last = current
        steps += 0.0 if current == LEARNER_ALONE and since_change < 1.0 else 100.0 * 0.25
        now += 0.25
    assert probes(policy)[0]["env_steps_per_s"][LEARNER_ALONE] == pytest.approx(100.0, rel=0.1)


def test_probe_order_cancels_a_linear_drift():
    """Both placements equally fast while the machine slows down steadily: ABBA measures them
    (almost) alike, where AB would favour the first."""
    policy = AdaptivePlacement(warmup_s=0.0, window_s=4.0, settle_s=0.0)
    now, steps = 0.0, 0.0
    while not probes(policy):
        policy.tick(now, int(steps), updates=int(steps), starved_s=now / 2)
        steps += (300.0 - 5.0 * now) * 0.1
        now += 0.1
    r = probes(policy)[0]["env_steps_per_s"]
    assert abs(r[SHARED] - r[LEARNER_ALONE]) / r[SHARED] < 0.02


def test_each_decision_is_said_in_one_line():
    assert decision_line({"at_s": 20.0, "chose": LEARNER_ALONE, "learner_starved": 0.012}) == (
        "placement: learner-alone, learner waiting 1% (the learner is the bottleneck: it stays "
        "alone)")
    assert "waiting 30% (the actors' CPUs starve it: probing shared)" in decision_line(
        {"at_s": 20.0, "chose": "probe", "learner_starved": 0.3})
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
