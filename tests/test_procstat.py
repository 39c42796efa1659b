"""CPU accounting from /proc: a busy process shows about one core, a sleeping one about none."""

import subprocess
import sys
import time

import pytest

from common.procstat import CpuWindow, cpu_seconds

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")


def test_cpu_seconds_of_a_gone_process_is_none():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    assert cpu_seconds(proc.pid) is None


def test_window_shares_tell_a_busy_process_from_a_sleeping_one():
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    idle = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        time.sleep(0.5)  # past interpreter start-up
        window = CpuWindow({"busy": busy, "idle": idle})
        assert window.report() is None  # not stopped yet
        window.start()
        time.sleep(1.5)
        window.stop()
        report = window.report()
    finally:
        busy.kill()
        idle.kill()
    shares = {name: p["share"] for name, p in report["processes"].items()}
    assert 0.6 < shares["busy"] <= 1.05  # one core, minus whatever the other tests' load takes
    assert shares["idle"] < 0.05
    assert report["total_share"] == pytest.approx(shares["busy"] + shares["idle"], abs=2e-3)
    assert 1.4 < report["window_s"] < 2.5
