"""common/run/priority.py on real processes: a service in a session of its own lowers its
autogroup's nice with its own; one in another's session leaves that session's group alone."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

AUTOGROUP = Path("/proc/self/autogroup")
AUTOGROUP_ENABLED = Path("/proc/sys/kernel/sched_autogroup_enabled")

pytestmark = pytest.mark.skipif(not AUTOGROUP.exists(), reason="needs Linux autogroup scheduling")

# the child reports what lower_priority said, its nice, and its autogroup line, which is empty
# for a process in the kernel's default group (a session never made a group of its own)
CHILD = ("import json, os; from common.run.priority import lower_priority; "
         "print(json.dumps([lower_priority(7), os.getpriority(os.PRIO_PROCESS, 0), "
         "open('/proc/self/autogroup').read().strip()]))")


def run_child(new_session: bool) -> tuple[bool, int, str]:
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True,
                         check=True, start_new_session=new_session, timeout=60)
    return tuple(json.loads(out.stdout))


@pytest.mark.skipif(not AUTOGROUP_ENABLED.exists() or AUTOGROUP_ENABLED.read_text().strip() != "1",
                    reason="autogroup scheduling is off on this kernel")
def test_a_session_leader_lowers_its_autogroup_with_its_nice():
    # as `make up` starts each service: os.nice alone would not order it below the learner
    lowered, nice, group = run_child(new_session=True)
    assert (lowered, nice) == (True, os.getpriority(os.PRIO_PROCESS, 0) + 7)
    assert group.endswith(" nice 7"), group


def test_a_process_in_another_session_leaves_that_sessions_group_alone():
    group_before = AUTOGROUP.read_text().strip()
    lowered, nice, child_group = run_child(new_session=False)
    assert (lowered, nice) == (False, os.getpriority(os.PRIO_PROCESS, 0) + 7)
    assert child_group == group_before == AUTOGROUP.read_text().strip()
