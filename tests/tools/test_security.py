"""``vlacell security init``: a random token, a CA and one certificate per identity, private keys private,
nothing overwritten by accident, and a zenohd configuration Zenoh accepts."""

from __future__ import annotations

import ipaddress
import json
import os
import stat
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec

from vlacell.contracts.topics import IDENTITIES
from vlacell.core.auth import read_token
from vlacell.tools import pki
from vlacell.tools.security import CERT_IDENTITIES, ROUTER_FILE, main, router_config


def test_init_writes_a_private_random_token_and_rotate_replaces_it(tmp_path: Path) -> None:
    secrets_dir = tmp_path / "secrets"
    assert main(["init", str(secrets_dir)]) == 0
    path = secrets_dir / "http_token"
    token = read_token(None, path)
    assert token is not None and len(token) >= 40
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    ca_before = (secrets_dir / "ca.pem").read_bytes()
    assert main(["init", str(secrets_dir)]) == 1, "existing credentials are never overwritten by accident"
    assert read_token(None, path) == token and (secrets_dir / "ca.pem").read_bytes() == ca_before
    assert main(["init", str(secrets_dir), "--rotate"]) == 0
    assert read_token(None, path) != token and (secrets_dir / "ca.pem").read_bytes() != ca_before
    assert not list(secrets_dir.glob("*.tmp"))


def test_every_identity_has_a_certificate_of_the_cell_ca_for_server_and_client(tmp_path: Path) -> None:
    assert main(["init", str(tmp_path), "--san", "10.0.0.2", "--san", "cell.example"]) == 0
    ca = x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes())
    assert set(CERT_IDENTITIES) == IDENTITIES | {"router"}
    for identity in CERT_IDENTITIES:
        pair = pki.load(tmp_path / f"{identity}.pem", tmp_path / f"{identity}.key")
        assert pki.common_name(pair.cert) == identity
        pair.cert.verify_directly_issued_by(ca)  # raises if the CA did not sign it
        public = pair.cert.public_key()
        assert isinstance(public, ec.EllipticCurvePublicKey) and isinstance(
            pair.key, ec.EllipticCurvePrivateKey
        )
        assert public.public_numbers() == pair.key.public_key().public_numbers()
        san = pair.cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert {identity, "localhost", "cell.example"} <= set(san.get_values_for_type(x509.DNSName))
        ips = set(san.get_values_for_type(x509.IPAddress))
        assert {ipaddress.ip_address("127.0.0.1"), ipaddress.ip_address("10.0.0.2")} <= ips
        usage = pair.cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {u.dotted_string for u in usage} == {"1.3.6.1.5.5.7.3.1", "1.3.6.1.5.5.7.3.2"}
        assert stat.S_IMODE((tmp_path / f"{identity}.key").stat().st_mode) == 0o600
    assert stat.S_IMODE((tmp_path / "ca.key").stat().st_mode) == 0o600
    constraints = ca.extensions.get_extension_for_class(x509.BasicConstraints).value
    assert constraints.ca and constraints.path_length == 0


def test_missing_pieces_are_filled_in_with_the_existing_ca(tmp_path: Path) -> None:
    assert main(["init", str(tmp_path)]) == 0
    ca = (tmp_path / "ca.pem").read_bytes()
    (tmp_path / "policy.pem").unlink()
    assert main(["init", str(tmp_path)]) == 0
    assert (tmp_path / "ca.pem").read_bytes() == ca
    pki.load(tmp_path / "policy.pem", tmp_path / "policy.key").cert.verify_directly_issued_by(
        x509.load_pem_x509_certificate(ca)
    )
    (tmp_path / "ca.key").unlink()
    (tmp_path / "robot.pem").unlink()
    assert main(["init", str(tmp_path)]) == 1, "no CA key: nothing can be signed"


def test_the_router_file_is_a_zenoh_config_with_mtls_and_the_table_s_access_control(tmp_path: Path) -> None:
    assert main(["init", str(tmp_path), "--cell", "line2", "--mount", "/run/secrets"]) == 0
    text = (tmp_path / ROUTER_FILE).read_text()
    config = zenoh.Config.from_json5(text)
    assert json.loads(config.get_json("mode")) == "router"
    assert json.loads(config.get_json("listen/endpoints")) == ["tls/0.0.0.0:7447"]
    tls = json.loads(config.get_json("transport/link/tls"))
    assert tls["enable_mtls"] is True and tls["listen_private_key"] == "/run/secrets/router.key"
    acl = json.loads(config.get_json("access_control"))
    assert acl["default_permission"] == "deny"
    assert "vlacell/line2/policy/actions" in {k for r in acl["rules"] for k in r["key_exprs"]}
    assert router_config("line2", "/run/secrets")["plugins"]["rest"]["http_port"] == "127.0.0.1:8000"


@pytest.mark.parametrize("args", [["init", "x", "--days", "0"], ["init", "x", "--cell", "a/b"]])
def test_bad_arguments_exit_2(args: list[str], tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([*args[:1], str(tmp_path / args[1]), *args[2:]])
    assert exit_info.value.code == 2


def test_group_shares_the_keys_and_the_token_but_never_the_ca_key(tmp_path: Path) -> None:
    gid = os.getgid()  # a group this user may give files to (the containers' 10001 needs root or membership)
    assert main(["init", str(tmp_path), "--group", str(gid)]) == 0
    for name in ("http_token", "camera.key", "router.key"):
        mode = (tmp_path / name).stat()
        assert stat.S_IMODE(mode.st_mode) == 0o640 and mode.st_gid == gid, name
    assert stat.S_IMODE((tmp_path / "ca.key").stat().st_mode) == 0o600
    assert stat.S_IMODE((tmp_path / "camera.pem").stat().st_mode) == 0o644
    (tmp_path / "camera.key").chmod(0o600)
    assert main(["init", str(tmp_path), "--group", str(gid)]) == 0, "on existing credentials too"
    assert stat.S_IMODE((tmp_path / "camera.key").stat().st_mode) == 0o640
