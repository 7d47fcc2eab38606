"""Diagnostic messages: bus round-trip checks and benchmarks."""

from __future__ import annotations

from pydantic import Field

from vlacell.contracts.messages.base import Message, NDArray, register


@register
class Ping(Message):
    """An echo request (or, on the pong topic, its echo).

    - ``sent_monotonic_ns``: ``time.monotonic_ns()`` of the sender just before publishing; CLOCK_MONOTONIC is
      system-wide on Linux, so a receiver on the same host can compute one-way latency from it.
    - ``payload``: opaque bytes of any size (an observation-sized array for load checks).
    - ``checksum``: CRC32 of ``payload``'s bytes, so the receiver can prove the bytes arrived intact.
    - ``echo_of_seq``: on an echo, the ``header.seq`` of the request it answers (None on a request).
    """

    SCHEMA = "vlacell.diag.Ping"
    VERSION = 1

    sent_monotonic_ns: int = Field(ge=0)
    payload: NDArray
    checksum: int = Field(ge=0, le=0xFFFFFFFF)
    echo_of_seq: int | None = Field(default=None, ge=0)
