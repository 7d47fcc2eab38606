"""Safe network defaults: loopback, no multicast, nothing beyond loopback unauthenticated unless asked."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import ValidationError

from vlacell.core.netpolicy import endpoint_host, link_problem
from vlacell.core.settings import BusSettings, ZenohMode
from vlacell.tools.security import init


@pytest.fixture(scope="module")
def credentials(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("credentials")
    init(directory)
    return directory


@pytest.mark.parametrize(
    ("endpoint", "proto", "host"),
    [("tcp/127.0.0.1:7447", "tcp", "127.0.0.1"), ("tls/[::1]:0#iface=lo", "tls", "::1"),
     ("tcp/0.0.0.0:7447", "tcp", "0.0.0.0"), ("tcp/router:7447?rto=1", "tcp", "router"),
     ("unixsock-stream//tmp/z.sock", "unixsock-stream", "/tmp/z.sock")],
)  # fmt: skip
def test_endpoint_host(endpoint: str, proto: str, host: str) -> None:
    assert endpoint_host(endpoint) == (proto, host)


@pytest.mark.parametrize(
    ("endpoint", "listening", "tls", "mtls", "insecure", "problem"),
    [
        ("tcp/127.0.0.1:7447", True, False, False, False, None),
        ("tcp/localhost:7447", False, False, False, False, None),
        ("tcp/0.0.0.0:7447", True, False, False, False, "plain tcp beyond loopback"),
        ("tcp/10.0.0.2:7447", False, False, False, False, "plain tcp beyond loopback"),
        ("tcp/10.0.0.2:7447", False, False, False, True, None),  # an isolated network, explicitly
        ("unixsock-stream//tmp/z.sock", True, False, False, False, None),
        ("tls/0.0.0.0:7447", True, False, False, False, "TLS has no certificates"),
        ("tls/0.0.0.0:7447", True, True, False, False, "without mutual TLS"),
        ("tls/0.0.0.0:7447", True, True, True, False, None),
        ("tls/10.0.0.2:7447", False, True, False, False, None),  # the router authenticates the client
    ],
)
def test_link_rules(
    endpoint: str, listening: bool, tls: bool, mtls: bool, insecure: bool, problem: str | None
) -> None:
    found = link_problem(endpoint, listening=listening, tls=tls, mtls=mtls, insecure=insecure)
    assert (found is None) if problem is None else (found is not None and problem in found), found


def test_defaults_listen_on_loopback_and_do_not_scout() -> None:
    bus = BusSettings()
    config = bus.zenoh_config()
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    router = BusSettings(mode=ZenohMode.ROUTER, listen_port=7447)
    assert router.default_listen() == ("tcp/127.0.0.1:7447",)
    assert BusSettings(mode=ZenohMode.CLIENT, connect=("tcp/127.0.0.1:7447",)).default_listen() == ()


@pytest.mark.parametrize(
    ("fields", "error"),
    [
        ({"listen": ("tcp/0.0.0.0:7447",)}, "would listen on tcp/0.0.0.0:7447 in plain tcp beyond loopback"),
        ({"network": True}, "would listen on tcp/[::]:0"),
        ({"multicast_scouting": True}, "multicast scouting would join any peer"),
        ({"connect": ("tcp/10.0.0.2:7447",)}, "would connect to tcp/10.0.0.2:7447"),
        ({"listen": ("tls/0.0.0.0:7447",)}, "TLS has no certificates"),
        ({"credentials": "/nonexistent"}, "no ca.pem there"),
    ],
)
def test_exposure_without_credentials_is_a_settings_error(fields: dict[str, object], error: str) -> None:
    with pytest.raises(ValidationError, match=re.escape(error)):
        BusSettings(**fields)


def test_one_setting_opens_the_network_with_credentials(credentials: Path) -> None:
    bus = BusSettings(network=True, credentials=credentials)
    config = bus.zenoh_config(identity="robot", cell="c1")
    assert json.loads(config.get_json("listen/endpoints")) == ["tls/[::]:0"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is True
    tls = json.loads(config.get_json("transport/link/tls"))
    assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
    assert tls["listen_certificate"].endswith("/robot.pem") and tls["root_ca_certificate"].endswith("/ca.pem")
    assert json.loads(config.get_json("access_control/default_permission")) == "deny", "a peer filters too"
    client = BusSettings(mode=ZenohMode.CLIENT, connect=("tls/10.0.0.2:7447",), credentials=credentials)
    assert (
        json.loads(client.zenoh_config(identity="robot", cell="c1").get_json("access_control/enabled"))
        is False
    )
    quiet = BusSettings(network=True, credentials=credentials, multicast_scouting=False)
    assert quiet.scouting is False, "an explicit multicast setting wins over network"
    with pytest.raises(ValueError, match=r"no camera2\.pem"):
        bus.zenoh_config(identity="camera2", cell="c1")


def test_a_service_asked_to_listen_on_every_interface_without_credentials_refuses_to_start() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "vlacell.tools.cli", "echo", "--bus.listen", "tcp/0.0.0.0:0", "--http-port", "0"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert "beyond loopback, unauthenticated" in done.stderr and "vlacell security init" in done.stderr
