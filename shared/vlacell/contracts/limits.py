"""Bounds on everything that crosses the wire: what a well-formed message may hold, and no more.

A payload larger than its topic's bound (:attr:`vlacell.contracts.topics.Topic.max_bytes`) is refused by the
transport before it is copied out of the network library or decoded, so a flood of huge payloads costs a
subscriber almost nothing. A message inside these bounds is safe for every consumer's arithmetic: stamps stay
far inside int64 (sums and differences of two stamps never overflow), a chunk cannot queue motion for longer
than its horizon, and no payload can nest deeper than a decoder's stack. The codec and the message models
enforce them; a payload outside them is rejected (counted, logged) like any other malformed one.
"""

from __future__ import annotations

from typing import Final

#: the largest stamp (ns since the Unix epoch, year 2116): a sum of two stays below 2**63
MAX_STAMP_NS: Final[int] = 2**62
#: the largest sequence number
MAX_SEQ: Final[int] = 2**62
#: the most steps one action chunk may carry (33 s at 30 Hz)
MAX_CHUNK_STEPS: Final[int] = 1000
#: the furthest a chunk's last step may lie after the observation it was computed from (ns)
MAX_CHUNK_HORIZON_NS: Final[int] = 60_000_000_000
#: the most dimensions of an action or a state vector
MAX_VECTOR_DIMS: Final[int] = 1024
#: the most cameras in a frame set
MAX_CAMERAS: Final[int] = 16
#: the largest image side (px)
MAX_IMAGE_SIDE_PX: Final[int] = 8192
#: how deep a payload's JSON body may nest (lists and objects)
MAX_NESTING: Final[int] = 32
#: the most raw blobs (arrays, bytes) one payload may carry
MAX_BLOBS: Final[int] = 256
#: the largest payload any topic carries (bytes): a frame set of three 2048x2048 RGB images fits
MAX_PAYLOAD_BYTES: Final[int] = 64 << 20
#: the largest payload of a small command or signal (twist, pose, joint, gripper, e-stop, chunk request, clock)
MAX_COMMAND_PAYLOAD_BYTES: Final[int] = 64 << 10
#: the largest action chunk a valid one can be: its steps of float32 actions and int64 stamps, plus its names
#: and header (about 4.4 MB)
MAX_CHUNK_PAYLOAD_BYTES: Final[int] = MAX_CHUNK_STEPS * (MAX_VECTOR_DIMS * 4 + 8) + (256 << 10)
#: the longest encoding string a payload may be published with (Zenoh itself fails on longer ones)
MAX_ENCODING_CHARS: Final[int] = 200
#: the fastest linear speed a command may ask for (m/s); the safety layer clamps far lower
MAX_COMMAND_SPEED_MPS: Final[float] = 10.0
#: the fastest angular / joint speed a command may ask for (rad/s)
MAX_COMMAND_SPEED_RADPS: Final[float] = 20.0
