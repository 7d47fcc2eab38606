"""Process life: a thread left at a real-time priority is moved back to the normal scheduler (children inherit it)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from tests.harness.paths import REPO

CHILD = """
import os, subprocess, sys
def child_policy():
    return subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"], capture_output=True,
                          text=True, check=True).stdout.strip()
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
inherited = child_policy()
from vlacell.core.lifecycle import normal_scheduling
moved = normal_scheduling()
again = normal_scheduling()
print(inherited, moved, again, os.sched_getscheduler(0), child_policy())
"""


def test_a_thread_left_at_real_time_priority_is_moved_back_and_its_children_with_it() -> None:
    probe = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, "
                            "os.sched_param(1))"], capture_output=True, check=False, timeout=30)  # fmt: skip
    if probe.returncode != 0:
        pytest.skip("this machine does not allow SCHED_FIFO (needs CAP_SYS_NICE)")
    done = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, check=True, timeout=30,
                          cwd=REPO)  # fmt: skip
    inherited, moved, again, after, child = done.stdout.split()
    fifo, other = str(os.SCHED_FIFO), str(os.SCHED_OTHER)
    assert inherited == fifo, "the positive control: a child inherits its starter's real-time policy"
    assert (moved, again, after, child) == ("True", "False", other, other), done.stdout


def test_a_thread_on_the_normal_scheduler_is_left_alone() -> None:
    from vlacell.core.lifecycle import normal_scheduling

    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    assert normal_scheduling() is False
