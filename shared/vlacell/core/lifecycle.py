"""A child process dies with its parent: the launcher's services never outlive ``vlacell up``, ``demo`` or ``eval``.

A launcher sets ``VLACELL_PARENT_PID`` in its children's environment; :func:`die_with_parent` (called at start by
every service) asks Linux to send this process SIGTERM when that parent ends, however it ends (SIGKILL too), so
the service stops gracefully (its recording closed, its token withdrawn). A parent already gone by then (the race
between ``fork`` and this call) makes the process exit at once. Elsewhere than Linux it does nothing. A launcher
of a foreign program binds it the same way with :func:`parent_death_preexec`.

:func:`normal_scheduling` puts the calling thread back on Linux's time-sharing scheduler. Zenoh's shared-memory
watchdog runs its threads at ``SCHED_FIFO`` 99, and a process's main thread has been seen there too (in a test
process, after hours of Zenoh sessions); a child inherits the policy of the thread that starts it, so every
service, evaluation cell and helper it started ran at real-time priority, and two busy children starved a 2-core
machine outright (a ``vfork`` waiting forever for its child to be scheduled). Every vlacell process calls it at
start and every launcher right before it starts a child.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import signal
import sys
from collections.abc import Callable

log = logging.getLogger(__name__)

#: the environment variable naming the parent a process must not outlive
PARENT_ENV = "VLACELL_PARENT_PID"
_PR_SET_PDEATHSIG = 1


_TIME_SHARING = tuple(
    getattr(os, name) for name in ("SCHED_OTHER", "SCHED_BATCH", "SCHED_IDLE") if hasattr(os, name)
)


def normal_scheduling() -> bool:
    """Move the calling thread from a real-time scheduling policy back to ``SCHED_OTHER`` (see the module
    docstring). Returns whether it was on a real-time one. A no-op where Linux's scheduler calls are missing;
    lowering a thread's policy needs no privilege, so it does not raise."""
    if not hasattr(os, "sched_getscheduler"):
        return False
    if os.sched_getscheduler(0) in _TIME_SHARING:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    log.warning("this thread ran at a real-time priority: moved back to the normal scheduler")
    return True


def die_with_parent(environ: dict[str, str] | None = None) -> bool:
    """Bind this process's life to the parent named in ``VLACELL_PARENT_PID``. Returns whether it is bound.

    Exits (status 1) when that parent is already gone. Raises ``ValueError`` for a value that is not a pid."""
    env = os.environ if environ is None else environ
    value = env.get(PARENT_ENV)
    if not value:
        return False
    if not value.isdigit():
        raise ValueError(f"{PARENT_ENV}={value!r} is not a process id")
    if not sys.platform.startswith("linux"):
        return False
    if _prctl()(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
        log.warning("could not ask to die with the parent", extra={"errno": ctypes.get_errno()})
        return False
    if os.getppid() != int(value):
        log.error("the parent is gone already: exiting", extra={"parent": value})
        raise SystemExit(1)
    return True


def parent_death_preexec() -> Callable[[], None] | None:
    """A ``preexec_fn`` for a child that is not a vlacell process (so cannot call :func:`die_with_parent`), such as
    ``lerobot-train``: between fork and exec it asks Linux to send the child SIGTERM when the thread that started it
    ends, however this process ends. None elsewhere than Linux. libc is looked up here, in the parent, so the child
    makes just the one foreign call."""
    if not sys.platform.startswith("linux"):
        return None
    prctl = _prctl()

    def bind() -> None:
        prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)

    return bind


def _prctl() -> Callable[..., int]:
    """libc's ``prctl`` (Linux)."""
    prctl: Callable[..., int] = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True).prctl
    return prctl
