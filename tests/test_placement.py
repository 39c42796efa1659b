"""cluster.placement: the adaptive choice between shared and learner-alone, and the affinity it
puts on real processes."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from common.config import ConfigError, preset
from services.cluster.placement import (LEARNER_ALONE, SHARED, AdaptivePlacement, Placer,
                                        cpu_sets, set_affinity)


def drive(policy: AdaptivePlacement, rates: dict[str, float], until: float, dt: float = 0.5,
          start: float = 0.0, steps: float = 0.0) -> tuple[list[str], float]:
    """Feed `policy` readings every `dt` s of a run whose env steps grow at rates[placement]
    (updates from the start); the placements it ran, and the env steps reached."""
    ran, now, current = [], start, policy.current
    while now < until:
        current = policy.tick(now, int(steps), updates=1)
        ran.append(current)
        steps += rates[current] * dt
        now += dt
    return ran, steps


def test_adaptive_keeps_the_faster_placement_and_probes_again():
    policy = AdaptivePlacement(window_s=4.0, settle_s=1.0, hold_s=60.0)
    ran, _ = drive(policy, {SHARED: 150.0, LEARNER_ALONE: 200.0}, until=30.0)
    [decision] = policy.decisions
    assert decision["chose"] == LEARNER_ALONE
    assert decision["env_steps_per_s"][SHARED] == pytest.approx(150.0, rel=0.05)
    assert decision["env_steps_per_s"][LEARNER_ALONE] == pytest.approx(200.0, rel=0.05)
    assert ran[-1] == LEARNER_ALONE and policy.current == LEARNER_ALONE
    # the probe ran in PROBE_ORDER, each placement in one stretch per window
    runs = [p for i, p in enumerate(ran) if i == 0 or ran[i - 1] != p]
    assert runs == [SHARED, LEARNER_ALONE, SHARED, LEARNER_ALONE]
    # the machine changes: the next probe, after hold_s, goes back to shared
    drive(policy, {SHARED: 210.0, LEARNER_ALONE: 140.0}, until=120.0, start=30.0)
    assert [d["chose"] for d in policy.decisions] == [LEARNER_ALONE, SHARED]
    assert policy.decisions[1]["at_s"] - policy.decisions[0]["at_s"] >= 60.0


def test_adaptive_waits_for_updates_and_leaves_settling_time_out():
    policy = AdaptivePlacement(window_s=4.0, settle_s=1.0)
    for t in range(10):  # no updates yet: nothing is probed
        assert policy.tick(float(t), env_steps=100 * t, updates=0) == SHARED
    # learner-alone's first second (settling) is a stall: it must not count against it
    steps, now, rates = 0, 10.0, {SHARED: 100.0, LEARNER_ALONE: 100.0}
    since_change, last = 0.0, None
    while not policy.decisions:
        current = policy.tick(now, int(steps), updates=1)
        since_change = 0.0 if current != last else since_change + 0.25
        last = current
        steps += 0.0 if current == LEARNER_ALONE and since_change < 1.0 else rates[current] * 0.25
        now += 0.25
    rates_seen = policy.decisions[0]["env_steps_per_s"]
    assert rates_seen[LEARNER_ALONE] == pytest.approx(100.0, rel=0.1)


def test_probe_order_cancels_a_linear_drift():
    """Both placements equally fast while the machine slows down steadily: ABBA measures them
    (almost) alike, where AB would favour the first."""
    policy = AdaptivePlacement(window_s=4.0, settle_s=0.0)
    now, steps = 0.0, 0.0
    while not policy.decisions:
        policy.tick(now, int(steps), updates=1)
        steps += (300.0 - 5.0 * now) * 0.1
        now += 0.1
    r = policy.decisions[0]["env_steps_per_s"]
    assert abs(r[SHARED] - r[LEARNER_ALONE]) / r[SHARED] < 0.02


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
