"""``vlacell router``: a Zenoh router for routed topologies, as a Python session in router mode.

There is no ``zenohd`` on PyPI; for local runs and tests a Python session opened in ``router`` mode routes
just as well. The docker deployment runs the ``eclipse/zenoh`` image by default; where that cannot be pulled,
``deploy/compose.router.yaml`` runs this command instead (the Dockerfile's ``router`` target), with the same
mutual TLS and the same access control (with credentials and a cell, the bus settings add the topic table's
``access_control`` to a router's configuration). It is a service on the runtime so that it has ``/healthz``
and ``/readyz`` like every other process of the cell.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from vlacell.contracts.ports import HTTP_PORTS, ZENOH_ROUTER_PORT
from vlacell.core.http import run_service
from vlacell.core.runtime import Service
from vlacell.core.settings import BusSettings, ServiceSettings, ZenohMode, load_settings


class RouterSettings(ServiceSettings):
    """Settings of the router (environment prefix ``VLACELL_ROUTER_``); it listens on 7447 by default."""

    model_config = SettingsConfigDict(env_prefix="VLACELL_ROUTER_")

    bus: BusSettings = Field(
        default=BusSettings(mode=ZenohMode.ROUTER, listen_port=ZENOH_ROUTER_PORT, multicast_scouting=False)
    )
    http_port: int = HTTP_PORTS["router"]

    @field_validator("bus", mode="before")
    @classmethod
    def _router_bus(cls, value: Any) -> Any:
        """Bus settings given in part (``--bus.listen ...``, the cell-wide ``VLACELL_BUS__*``) keep the router's
        role, port and scouting defaults: the mode is always ``router`` (a cell-wide ``client`` is the services')."""
        if isinstance(value, dict):
            return {"listen_port": ZENOH_ROUTER_PORT, "multicast_scouting": False, **value, "mode": "router"}
        return value


class RouterService(Service):
    """Routes; has no topics of its own."""

    name = "router"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the router until SIGTERM/SIGINT."""
    settings = load_settings(RouterSettings, argv, "vlacell router")
    return run_service(RouterService(), settings)
