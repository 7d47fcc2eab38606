"""The cell's clock: what time it is in the cell when the twin's simulated time is the cell's time."""

from __future__ import annotations

from pydantic import Field

from vlacell.contracts.messages.base import Message, register


@register
class ClockTick(Message):
    """The cell's time, published by the twin's robot service on every control tick (like ROS ``/clock``).

    - ``header.stamp_ns``: the cell's time, ns since the Unix epoch (the twin's simulated clock: it starts at the
      host's time and then advances with the simulation, faster or slower than the wall clock, never backwards).
    - ``real_time_factor``: simulated seconds per wall second over the last second (1.0 = real time; 0 while
      paused).
    - ``paused``: the twin is holding time still, waiting for the policy (lockstep).
    """

    SCHEMA = "vlacell.clock.ClockTick"
    VERSION = 1

    real_time_factor: float = Field(ge=0.0, le=1e6)
    paused: bool = False
