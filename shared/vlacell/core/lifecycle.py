"""A child process dies with its parent: the launcher's services never outlive ``vlacell up``, ``demo`` or ``eval``.

A launcher sets ``VLACELL_PARENT_PID`` in its children's environment; :func:`die_with_parent` (called at start by
every service) asks Linux to send this process SIGTERM when that parent ends, however it ends (SIGKILL too), so
the service stops gracefully (its recording closed, its token withdrawn). A parent already gone by then (the race
between ``fork`` and this call) makes the process exit at once. Elsewhere than Linux it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import signal
import sys

log = logging.getLogger(__name__)

#: the environment variable naming the parent a process must not outlive
PARENT_ENV = "VLACELL_PARENT_PID"
_PR_SET_PDEATHSIG = 1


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
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
        log.warning("could not ask to die with the parent", extra={"errno": ctypes.get_errno()})
        return False
    if os.getppid() != int(value):
        log.error("the parent is gone already: exiting", extra={"parent": value})
        raise SystemExit(1)
    return True
