"""common/priority.py on real processes: a service in a session of its own lowers its
autogroup's nice with its own; one in another's session leaves that session's group alone."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(not os.path.exists("/proc/self/autogroup"),
                                reason="needs Linux autogroup scheduling")

CHILD = ("import os; from common.priority import lower_priority; "
         "print(lower_priority(7), os.getpriority(os.PRIO_PROCESS, 0), "
         "open('/proc/self/autogroup').read().split()[-1])")


def run_child(new_session: bool) -> list[str]:
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True,
                         check=True, start_new_session=new_session, timeout=60)
    return out.stdout.split()


def test_a_session_leader_lowers_its_autogroup_with_its_nice():
    # as `make up` starts each service: os.nice alone would not order it below the learner
    assert run_child(new_session=True) == ["True", str(os.getpriority(os.PRIO_PROCESS, 0) + 7), "7"]


def test_a_process_in_another_session_leaves_that_sessions_group_alone():
    group_nice = open("/proc/self/autogroup").read().split()[-1]
    lowered, nice, child_group_nice = run_child(new_session=False)
    assert lowered == "False" and nice == str(os.getpriority(os.PRIO_PROCESS, 0) + 7)
    assert child_group_nice == group_nice == open("/proc/self/autogroup").read().split()[-1]
