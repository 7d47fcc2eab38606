"""``vlacell security init DIR``: the cell's credentials, made on this machine.

    vlacell security init deploy/secrets                   # everything missing in DIR; refuses to overwrite
    vlacell security init deploy/secrets --san 10.0.0.2    # also valid for the address other hosts dial
    vlacell security init deploy/secrets --rotate          # new token, new CA, new certificates

What DIR then holds:

- ``http_token``: the bearer token of every control plane (32 random bytes, URL-safe base64), for
  ``VLACELL_HTTP_TOKEN_FILE``;
- ``ca.pem`` / ``ca.key``: the cell's certificate authority (keep ``ca.key`` off the cell's hosts once the
  certificates are made: whoever holds it can mint any identity);
- ``<identity>.pem`` / ``<identity>.key`` for the router and each identity of the topic table (robot, camera,
  policy, recorder, console, teleop, replay, evaluator, eval, demo, bus-check, echo, device, status), for
  ``bus.credentials=DIR``: mutual TLS, and the router's access control by certificate name;
- ``zenohd.json5``: the router configuration for ``zenohd`` (the compose cell's ``eclipse/zenoh``): TLS with
  mutual authentication on port 7447 and the access control generated from the topic table, with the
  certificate paths under ``--mount`` (where the compose file mounts them).

Keys and the token are written with mode 0600; ``--group GID`` makes the identities' keys and the token readable
by that group (0640), for containers whose user is in it (the images' ``vlacell`` user is in group 10001):
Compose bind-mounts file secrets with the host file's owner and mode. Exit status: 0 written (or shared with
the group), 1 when everything exists already (without ``--rotate``) or cannot be written, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vlacell.contracts.ports import ZENOH_ROUTER_PORT
from vlacell.contracts.topics import IDENTITIES, validate_cell
from vlacell.core.acl import access_control
from vlacell.core.settings import CA_FILE
from vlacell.tools import pki
from vlacell.tools.cli import say

TOKEN_FILE = "http_token"
CA_KEY_FILE = "ca.key"
ROUTER_FILE = "zenohd.json5"
ROUTER_IDENTITY = "router"
#: every certificate the directory holds
CERT_IDENTITIES: tuple[str, ...] = (ROUTER_IDENTITY, *sorted(IDENTITIES))


def write_token(directory: Path) -> Path:
    """Write a new random token to ``directory/http_token`` (mode 0600, never world-readable), replacing any.
    Raises ``OSError`` when it cannot be written."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / TOKEN_FILE
    pki.write_private(path, (secrets.token_urlsafe(32) + "\n").encode())
    return path


def router_config(cell: str, mount: str, listen_port: int = ZENOH_ROUTER_PORT) -> dict[str, Any]:
    """``zenohd``'s configuration for ``cell``: TLS + mutual authentication on every interface (inside its
    container), no multicast, no shared memory, the topic table's access control, and the REST plugin on the
    container's loopback only (the compose health check)."""
    validate_cell(cell)
    return {
        "mode": "router",
        "listen": {"endpoints": [f"tls/0.0.0.0:{listen_port}"]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "shared_memory": {"enabled": False},
            "link": {
                "tls": {
                    "root_ca_certificate": f"{mount}/{CA_FILE}",
                    "listen_certificate": f"{mount}/{ROUTER_IDENTITY}.pem",
                    "listen_private_key": f"{mount}/{ROUTER_IDENTITY}.key",
                    "enable_mtls": True,
                    "verify_name_on_connect": True,
                }
            },
        },
        "access_control": access_control(cell),
        "adminspace": {"enabled": True, "permissions": {"read": True, "write": False}},
        "plugins": {"rest": {"http_port": "127.0.0.1:8000"}},
    }


def init(
    directory: Path,
    *,
    rotate: bool = False,
    extra_names: Sequence[str] = (),
    days: int = 365,
    cell: str = "default",
    mount: str = "/run/secrets",
) -> list[Path]:
    """Write whatever of the credentials is missing in ``directory`` (everything with ``rotate``); return the
    files written (empty: all existed). Raises ``ValueError`` when ``ca.pem`` exists without ``ca.key`` (no
    new certificate can be signed: ``--rotate``), ``OSError`` when a file cannot be written."""
    directory.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    token = directory / TOKEN_FILE
    if rotate or not token.exists():
        written.append(write_token(directory))
    ca_cert, ca_key = directory / CA_FILE, directory / CA_KEY_FILE
    if rotate or not ca_cert.exists():
        ca = pki.make_ca()
        pki.write_private(ca_key, ca.key_pem())
        pki.write_public(ca_cert, ca.cert_pem())
        written += [ca_cert, ca_key]
        rotate = True  # a new CA: every certificate must be signed again
    missing = [i for i in CERT_IDENTITIES if rotate or not (directory / f"{i}.pem").exists()]
    if missing:
        if not ca_key.exists():
            raise ValueError(f"{ca_cert} exists without {ca_key}: cannot sign new certificates (--rotate)")
        ca = pki.load(ca_cert, ca_key)
        for identity in missing:
            pair = pki.issue(ca, identity, extra_names=extra_names, days=days)
            pki.write_private(directory / f"{identity}.key", pair.key_pem())
            pki.write_public(directory / f"{identity}.pem", pair.cert_pem())
            written += [directory / f"{identity}.pem", directory / f"{identity}.key"]
    router = directory / ROUTER_FILE
    if written or not router.exists():
        text = "// zenohd for the compose cell, written by `vlacell security init` (do not edit: rerun it)\n"
        pki.write_public(router, (text + json.dumps(router_config(cell, mount), indent=2) + "\n").encode())
        written.append(router)
    return written


def share_with_group(directory: Path, gid: int) -> list[Path]:
    """Make the identities' keys and the token readable by group ``gid`` (mode 0640; the CA key stays 0600): a
    container's user of that group can then read what Compose bind-mounts as its secrets. Returns the files
    changed. Raises ``OSError`` (e.g. ``PermissionError`` for a group this user may not give files to)."""
    changed = []
    for path in [directory / TOKEN_FILE, *(directory / f"{i}.key" for i in CERT_IDENTITIES)]:
        if path.exists():
            os.chown(path, -1, gid)
            os.chmod(path, 0o640)
            changed.append(path)
    return changed


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (see the module docstring)."""
    parser = argparse.ArgumentParser(prog="vlacell security", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    cmd = sub.add_parser("init", help="write the cell's credentials into DIR")
    cmd.add_argument("directory", type=Path)
    cmd.add_argument("--rotate", action="store_true", help="replace every credential (restart the cell)")
    cmd.add_argument("--san", action="append", default=[], metavar="NAME",
                     help="another host name or address every certificate answers to (repeatable)")  # fmt: skip
    cmd.add_argument("--days", type=int, default=365, help="validity of the certificates (days)")
    cmd.add_argument("--cell", default="default", help="the cell whose access control zenohd.json5 holds")
    cmd.add_argument("--mount", default="/run/secrets", help="where zenohd finds DIR's files (its container)")
    cmd.add_argument("--group", type=int, metavar="GID",
                     help="make the keys and the token readable by this group (0640): the images' user is in "
                          "group 10001, so `--group 10001` lets the compose containers read their secrets")  # fmt: skip
    args = parser.parse_args(argv)
    if args.days < 1:
        parser.error("--days must be at least 1")
    try:
        validate_cell(args.cell)
    except ValueError as exc:
        parser.error(str(exc))
    try:
        written = init(args.directory, rotate=args.rotate, extra_names=args.san, days=args.days,
                       cell=args.cell, mount=args.mount)  # fmt: skip
    except (ValueError, OSError) as exc:
        say(f"error: {exc}", err=True)
        return 1
    if args.group is not None:
        try:
            shared = share_with_group(args.directory, args.group)
        except OSError as exc:
            say(f"error: cannot give the keys to group {args.group}: {exc}", err=True)
            return 1
        say(
            f"{len(shared)} keys and the token are readable by group {args.group} (mode 0640; ca.key stays 0600)"
        )
        if not written:
            return 0
    if not written:
        say(f"error: {args.directory} holds every credential already (--rotate replaces them)", err=True)
        return 1
    say(f"wrote {len(written)} files in {args.directory} (keys and token mode 0600)")
    say(f"  the cell's services and tools: --bus.credentials {args.directory} (VLACELL_BUS__CREDENTIALS)")
    say(f"  HTTP: VLACELL_HTTP_TOKEN_FILE={args.directory / TOKEN_FILE}")
    return 0
