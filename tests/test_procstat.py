"""CPU accounting and process state from /proc: a busy process shows about one core, a sleeping
one about none; a stopped one is seen as stopped."""

import os
import signal
import subprocess
import sys
import time

import pytest

from common.run.procstat import CpuWindow, cpu_seconds, stopped

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")


def test_cpu_seconds_of_a_gone_process_is_none():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    assert cpu_seconds(proc.pid) is None


BUSY = ("import signal, time\n"
        "signal.signal(signal.SIGUSR1, lambda *_: print(time.process_time(), flush=True))\n"
        "while True: pass")


def test_window_shares_tell_a_busy_process_from_a_sleeping_one():
    """The busy process's share is its own CPU clock over the window, whatever the load."""
    busy = subprocess.Popen([sys.executable, "-c", BUSY], stdout=subprocess.PIPE, text=True)
    idle = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        time.sleep(0.5)  # past interpreter start-up
        window = CpuWindow({"busy": busy, "idle": idle})
        assert window.report() is None  # not stopped yet
        busy.send_signal(signal.SIGUSR1)
        own_start = float(busy.stdout.readline())
        window.start()
        time.sleep(1.5)
        window.stop()
        busy.send_signal(signal.SIGUSR1)
        own_end = float(busy.stdout.readline())
        report = window.report()
    finally:
        busy.kill()
        idle.kill()
    shares = {name: p["share"] for name, p in report["processes"].items()}
    own_share = (own_end - own_start) / report["window_s"]
    assert own_share > 0.1  # it did run
    assert shares["busy"] == pytest.approx(own_share, abs=0.1)
    assert shares["idle"] < 0.05
    assert report["total_share"] == pytest.approx(shares["busy"] + shares["idle"], abs=2e-3)
    assert 1.4 < report["window_s"] < 2.5


def test_a_stopped_process_is_seen_as_stopped():
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        assert not stopped(child.pid)
        os.kill(child.pid, signal.SIGSTOP)
        deadline = time.monotonic() + 5
        while not stopped(child.pid) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert stopped(child.pid)
        os.kill(child.pid, signal.SIGCONT)
        time.sleep(0.05)
        assert not stopped(child.pid)
    finally:
        child.kill()
        child.wait()
    assert not stopped(child.pid)  # gone
