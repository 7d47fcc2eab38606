"""Where the cell's processes listen by default: one place for every default port.

HTTP control planes: router 8000, camera 8001, policy 8002, robot 8003, recorder 8004, console 8005, echo 8009.
Zenoh: a router listens on 7447. Each service's settings take its default from here; tools (``vlacell status``,
``vlacell up``, the episode client) ask the same ports.
"""

from __future__ import annotations

from typing import Final

#: default HTTP port of each process of the cell
HTTP_PORTS: Final[dict[str, int]] = {
    "router": 8000,
    "camera": 8001,
    "policy": 8002,
    "robot": 8003,
    "recorder": 8004,
    "console": 8005,
    "echo": 8009,
}
#: the four services of a cell, in start order
SERVICES: Final[tuple[str, ...]] = ("robot", "camera", "policy", "recorder")
#: services a cell may add: the operator console (started last: it only watches and relays)
OPTIONAL_SERVICES: Final[tuple[str, ...]] = ("console",)
#: default Zenoh port of a router
ZENOH_ROUTER_PORT: Final[int] = 7447


def local_url(service: str) -> str:
    """The default control-plane URL of ``service`` on this host. Raises ``KeyError`` for an unknown one."""
    return f"http://127.0.0.1:{HTTP_PORTS[service]}"
