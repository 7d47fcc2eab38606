"""Knowing, from any coroutine, that the process was asked to stop (SIGTERM or SIGINT).

uvicorn's graceful shutdown waits for open responses *before* the app's lifespan stops the service, so an
endless response (an MJPEG stream, a WebSocket) that only watched the service would hold the shutdown for
uvicorn's whole grace period. :class:`ShutdownWatch` chains a Python-level handler in front of the one
already installed; the asyncio loop's own signal handling keeps working (it is woken through the wakeup fd).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any

_Handler = Callable[[int, FrameType | None], Any] | int | None


class ShutdownWatch:
    """``triggered`` becomes True on SIGTERM or SIGINT (see the module docstring). Install and uninstall from
    the main thread (elsewhere both do nothing); the handler it chains to keeps running as before."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.triggered = False
        self._previous: dict[signal.Signals, _Handler] = {}

    def install(self) -> None:
        if threading.current_thread() is not threading.main_thread() or self._previous:
            return
        for sig in self.SIGNALS:
            self._previous[sig] = signal.getsignal(sig)
            signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.triggered = True
        previous = self._previous.get(signal.Signals(signum))
        if callable(previous):
            previous(signum, frame)

    def uninstall(self) -> None:
        """Restore the previous handlers where nobody replaced ours since."""
        if threading.current_thread() is not threading.main_thread():
            return
        for sig, previous in self._previous.items():
            if signal.getsignal(sig) == self._on_signal:
                signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
        self._previous.clear()
