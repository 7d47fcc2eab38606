"""Which Zenoh links may be opened: nothing reaches beyond loopback unauthenticated unless asked to.

The rules, applied to a finished Zenoh configuration (from settings, a file, or both):

- a ``tcp``/``udp``/``ws`` (plain) endpoint, listening or connecting, must be on loopback (``127.0.0.0/8``,
  ``::1``, ``localhost``); ``unixsock-stream`` and ``vsock`` never leave the host;
- a ``tls``/``quic`` endpoint needs TLS configured (``transport/link/tls/root_ca_certificate``), and a
  listener beyond loopback needs mutual authentication (``enable_mtls``): a server certificate alone would
  let any client in;
- multicast scouting joins whatever peers answer on the segment, so it needs TLS too.

``insecure`` (``bus.insecure``) lifts the plain-link and scouting rules for an isolated network you trust.
Pure functions over the configuration's JSON; :func:`exposure_problem` returns the first problem as a sentence
that says how to fix it.
"""

from __future__ import annotations

import ipaddress
import json
from typing import Any

import zenoh

#: links that never leave the host
LOCAL_PROTOCOLS: frozenset[str] = frozenset({"unixsock-stream", "unixpipe", "vsock", "shm"})
#: links that carry TLS (authentication is configured under transport/link/tls)
TLS_PROTOCOLS: frozenset[str] = frozenset({"tls", "quic"})

_FIX = (
    "make the cell's credentials with `vlacell security init DIR`, set bus.credentials=DIR and use tls/ "
    "endpoints; or keep to 127.0.0.1; or set bus.insecure for an isolated network you trust"
)


def endpoint_host(endpoint: str) -> tuple[str, str]:
    """(protocol, host) of a Zenoh endpoint such as ``tcp/127.0.0.1:7447`` or ``tls/[::1]:0#iface=lo``."""
    proto, _, rest = endpoint.partition("/")
    address = rest.split("?", 1)[0].split("#", 1)[0]
    if address.startswith("["):
        host = address[1:].split("]", 1)[0]
    else:
        host = address.rsplit(":", 1)[0] if ":" in address else address
    return proto, host


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) names this host only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _endpoints(config: zenoh.Config, key: str, mode: str) -> list[str]:
    value = json.loads(config.get_json(key))
    if isinstance(value, dict):  # Zenoh's per-mode form: {router: [...], peer: [...], client: [...]}
        value = value.get(mode, [])
    return [str(e) for e in value or []]


def _get(config: zenoh.Config, key: str) -> Any:
    try:
        return json.loads(config.get_json(key))
    except zenoh.ZError:
        return None


def link_problem(endpoint: str, *, listening: bool, tls: bool, mtls: bool, insecure: bool) -> str | None:
    """Why this endpoint may not be opened, or None."""
    proto, host = endpoint_host(endpoint)
    verb = "listen on" if listening else "connect to"
    if proto in LOCAL_PROTOCOLS:
        return None
    if proto in TLS_PROTOCOLS:
        if not tls:
            return f"cannot {verb} {endpoint}: TLS has no certificates: {_FIX}"
        if listening and not mtls and not is_loopback(host):
            return (
                f"would {verb} {endpoint} without mutual TLS: any client could join. Set bus.credentials "
                "(it turns mutual authentication on) or enable_mtls in the Zenoh file"
            )
        return None
    if is_loopback(host) or insecure:
        return None
    return f"would {verb} {endpoint} in plain {proto} beyond loopback, unauthenticated: {_FIX}"


def exposure_problem(config: zenoh.Config, *, insecure: bool = False) -> str | None:
    """The first reason ``config`` would expose this process to the network unauthenticated, or None."""
    mode = str(_get(config, "mode") or "peer")
    tls = bool(_get(config, "transport/link/tls/root_ca_certificate"))
    mtls = bool(_get(config, "transport/link/tls/enable_mtls"))
    listen = _endpoints(config, "listen/endpoints", mode)
    if mode != "client" and not listen:  # Zenoh's own default: every interface
        return f"a {mode} without bus.listen would listen on every interface (Zenoh's default)"
    for listening, endpoints in ((True, listen), (False, _endpoints(config, "connect/endpoints", mode))):
        for endpoint in endpoints:
            problem = link_problem(endpoint, listening=listening, tls=tls, mtls=mtls, insecure=insecure)
            if problem:
                return problem
    if _get(config, "scouting/multicast/enabled") and not (tls and mtls) and not insecure:
        return f"multicast scouting would join any peer on the network unauthenticated: {_FIX}"
    return None
