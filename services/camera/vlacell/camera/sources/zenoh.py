"""The ``zenoh`` source: a camera device stream on the bus (``camera/device/<camera>``: the twin's renderer or a
networked camera), delivered into a latest-wins slot.

The subscription is a callback subscription (:meth:`vlacell.core.bus.Bus.subscribe` with ``callback=``): Zenoh's
delivery thread decodes and validates the :class:`~vlacell.contracts.messages.CameraFrame`, then the callback only puts
it into the slot (replacing an unread one) and notifies :meth:`ZenohSource.read`, which waits on a
``threading.Condition`` on the capture thread. No asyncio hop, no queue.

- ``capture_ns`` of a frame is its ``header.stamp_ns``: the device's capture time (the twin's simulated time,
  which tracks wall time in realtime mode), not the arrival time. ``sequence`` is ``header.seq``.
- Pixels: ``rgb8`` frames as they arrive (a read-only view of the received payload, no copy); ``jpeg``
  frames decoded (``order`` then describes the channel order the device encoded).
- Life cycle: the subscription is declared when the source is built (on the event loop, as the bus requires)
  and lives until the bus closes. :meth:`~ZenohSource.open` arms the slot, :meth:`~ZenohSource.close`
  disarms and empties it, so a reconnect never delivers a frame older than the re-open.

Threading: the callback runs on Zenoh's threads, ``open`` / ``read`` / ``close`` on the capture thread; the
slot is guarded by one condition variable. ``close`` is also safe from any other thread (it wakes a
blocked ``read``, which then raises :class:`SourceError`).
"""

from __future__ import annotations

import math
import threading
from typing import Any, Literal

import numpy as np
from pydantic import Field

from vlacell.camera.sources.base import (
    ChannelOrder,
    FrameSource,
    RawFrame,
    SourceConfig,
    SourceContext,
    SourceError,
    register_source,
)
from vlacell.contracts.jpeg import decode_jpeg
from vlacell.contracts.messages import CameraFrame, PixelFormat
from vlacell.contracts.topics import CAMERA_DEVICE
from vlacell.core.bus import Received, Subscription

#: how often (host seconds) a waiting read looks at its clock (which may be the cell's, moved by the bus)
_POLL_S = 0.05


class ZenohSource(FrameSource):
    """One device stream from the bus (see the module docstring).

    Raises :class:`SourceError` at construction when ``context.bus`` is None or the bus is not open.
    """

    def __init__(self, config: ZenohSourceConfig, context: SourceContext) -> None:
        if context.bus is None:
            raise SourceError(
                f"the zenoh source of device stream {config.camera!r} needs the bus (SourceContext.bus is "
                "None): it runs inside the camera service, or pass a SourceContext with an open bus"
            )
        if not context.bus.is_open:
            raise SourceError(f"the zenoh source of device stream {config.camera!r} needs an open bus")
        self.config = config
        self._clock = context.clock
        self._cond = threading.Condition()
        self._slot: CameraFrame | None = None
        self._armed = False
        self._size: tuple[int, int] | None = None
        #: device frames replaced in the slot before a read took them (thread-safe counter, under the lock)
        self.overwritten = 0
        #: device frames received while armed
        self.received = 0
        self.subscription: Subscription[CameraFrame] = context.bus.subscribe(
            CAMERA_DEVICE, callback=self._on_frame, camera=config.camera
        )

    @property
    def nominal_size(self) -> tuple[int, int] | None:
        """(width, height) of the last frame received, None before the first (a stream announces no size)."""
        return self._size

    def _on_frame(self, received: Received[CameraFrame]) -> None:
        """Zenoh thread: latest wins. Quick and non-blocking (the bus counts an exception as a drop)."""
        with self._cond:
            if not self._armed:
                return
            if self._slot is not None:
                self.overwritten += 1
            self._slot = received.message
            self.received += 1
            self._cond.notify()

    def open(self) -> None:
        """Arm the slot: frames arriving from now on are delivered. Never raises."""
        with self._cond:
            self._armed = True
            self._slot = None

    def close(self) -> None:
        """Disarm and empty the slot, wake a waiting :meth:`read` (idempotent, any thread)."""
        with self._cond:
            self._armed = False
            self._slot = None
            self._cond.notify_all()

    def read(self, timeout_s: float) -> RawFrame:
        """The newest device frame not read yet, waiting up to ``timeout_s`` for one.

        The timeout counts on the context's clock: on the cell's clock (the twin's time) a twin holding its
        time for the policy delivers no frames, and that is not a failure.

        Raises :class:`SourceError` when not open (or closed while waiting), when no frame arrives in time,
        for an undecodable JPEG or a frame that is not (H, W, 3) uint8; ``ValueError`` for a negative or
        non-finite timeout.
        """
        if not math.isfinite(timeout_s) or timeout_s < 0:
            raise ValueError(f"timeout_s is a finite number >= 0, got {timeout_s}")
        clock = self._clock
        deadline_ns = clock.monotonic_ns() + round(timeout_s * 1e9)
        key = self.subscription.key
        with self._cond:
            while self._slot is None:
                if not self._armed:
                    raise SourceError(f"zenoh source {key} is not open")
                remaining_s = (deadline_ns - clock.monotonic_ns()) / 1e9
                if remaining_s <= 0:
                    raise SourceError(f"no frame on {key} within {timeout_s:g} s")
                self._cond.wait(min(remaining_s, _POLL_S))
            message, self._slot = self._slot, None
        pixels = self._pixels(message, key)
        self._size = (int(pixels.shape[1]), int(pixels.shape[0]))
        return RawFrame(
            pixels=pixels,
            capture_ns=message.header.stamp_ns,
            order=self.config.order,
            sequence=message.header.seq,
        )

    @staticmethod
    def _pixels(message: CameraFrame, key: str) -> np.ndarray[Any, np.dtype[np.uint8]]:
        if message.pixel_format is PixelFormat.JPEG:
            assert message.jpeg is not None  # the message validator guarantees it
            try:
                pixels = decode_jpeg(message.jpeg)
            except ValueError as exc:
                raise SourceError(f"undecodable JPEG frame on {key}: {exc}") from exc
        else:
            assert message.pixels is not None
            pixels = message.pixels
        if pixels.dtype != np.uint8 or pixels.ndim != 3 or pixels.shape[2] != 3:
            raise SourceError(f"frame on {key} is {pixels.dtype} {pixels.shape}, expected uint8 (H, W, 3)")
        return pixels


@register_source("zenoh", ZenohSource)
class ZenohSourceConfig(SourceConfig):
    """Configuration of the ``zenoh`` source.

    - ``camera``: the device stream's name, the ``{camera}`` of ``camera/device/{camera}`` (the twin publishes
      ``top``, ``side``, ``wrist``).
    - ``order``: the channel order of the device's pixels (the twin renders RGB).
    """

    type: Literal["zenoh"] = "zenoh"
    camera: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_\-]+$")
    order: ChannelOrder = ChannelOrder.RGB
