"""Lowering a service's CPU priority so that it counts against the processes of other sessions
(Linux autogroup scheduling).

With autogroup on (`/proc/sys/kernel/sched_autogroup_enabled`, the default of most desktop
and many server kernels) every session is a scheduling group, and the CPU is shared between
groups by the group's nice value; a process's own nice only orders it within its group. `make
up` starts each service in a session of its own, so `os.nice(10)` alone gave an actor no
lower priority than the learner at all: the group nice has to be set too.
"""

from __future__ import annotations

import os

AUTOGROUP = "/proc/self/autogroup"


def lower_priority(niceness: int) -> bool:
    """os.nice(`niceness`) for this process and, when it leads a session of its own (its
    autogroup holds no other session's processes), the same nice for its autogroup. True when
    the autogroup's nice was set."""
    os.nice(niceness)
    if not hasattr(os, "getsid") or os.getsid(0) != os.getpid():
        return False  # started in someone else's session: lowering the group would lower them
    try:
        with open(AUTOGROUP, "w") as group:
            group.write(str(niceness))
    except OSError:  # no autogroup support (another OS or kernel build): os.nice alone applies
        return False
    return True
