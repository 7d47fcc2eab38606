"""The deployment files agree with the code: commands, settings, ports, health checks, images, profiles.

Docker itself is not needed (no daemon here): the compose files are parsed with PyYAML, interpolated with
their defaults, and every ``VLACELL_*`` variable is fed to the service's real settings class. ``docker
compose config`` runs too where the compose plugin is installed.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import tomllib
from collections.abc import Iterator
from enum import Enum
from http.server import BaseHTTPRequestHandler, HTTPServer
from pathlib import Path
from typing import Any

import pytest
import yaml
import zenoh
from pydantic import BaseModel

from tests.conftest import REPO
from vlacell.core.settings import CELL_WIDE_FIELDS, ServiceSettings
from vlacell.tools.cli import COMMANDS
from vlacell.tools.security import ROUTER_FILE, init

DEPLOY = REPO / "deploy"
FILES = ("compose.yaml", "compose.edge.yaml")
#: what a deployer sets: the variables a file requires (``${VAR:?message}``) or a profile needs
DEPLOYER = {"VLACELL_UR_HOST": "192.0.2.10", "VLACELL_WORKSTATION": "192.0.2.20"}
TRUE = {"1", "true", "yes", "on"}


class _Loader(yaml.SafeLoader):
    """Safe loading plus compose's ``!reset`` tag (read as ``None``) and ``!override`` (the value itself)."""


def _override(loader: yaml.SafeLoader, node: yaml.Node) -> Any:
    if isinstance(node, yaml.MappingNode):
        return loader.construct_mapping(node, deep=True)
    if isinstance(node, yaml.SequenceNode):
        return loader.construct_sequence(node, deep=True)
    return loader.construct_scalar(node)  # type: ignore[arg-type]


_Loader.add_constructor("!reset", lambda loader, node: None)
_Loader.add_constructor("!override", _override)


def load(name: str) -> dict[str, Any]:
    doc = yaml.load((DEPLOY / name).read_text(), Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader
    assert isinstance(doc, dict)
    return doc


_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?[-?])([^}]*))?\}|\$\$")


def interpolate(value: str) -> str:
    """Compose interpolation with :data:`DEPLOYER`'s values, else the file's defaults (never the host's
    environment)."""

    def one(match: re.Match[str]) -> str:
        if match.group(0) == "$$":
            return "$"
        name, op, arg = match.groups()
        if name in DEPLOYER:
            return DEPLOYER[name]
        assert op not in (":?", "?"), f"${{{name}}} is required: give it a test value in DEPLOYER"
        return arg if op in (":-", "-") else ""

    return _VAR.sub(one, value)


def variables(text: str) -> set[str]:
    return {m.group(1) for m in _VAR.finditer(text) if m.group(1)}


def vlacell_services() -> Iterator[tuple[str, str, dict[str, Any]]]:
    """(file, name, service) of every service built from this repository's Dockerfile."""
    for file in FILES:
        for name, service in load(file)["services"].items():
            if "build" in service:
                yield file, name, service


SERVICES = [pytest.param(f, n, s, id=f"{f}:{n}") for f, n, s in vlacell_services()]


def environment(service: dict[str, Any]) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    return {key: interpolate(str(value)) for key, value in env.items()}


# -- the Dockerfile ----------------------------------------------------------------------------------------


def dockerfile_stages() -> dict[str, list[tuple[str, str]]]:
    """Stage name -> its instructions as (KEYWORD, arguments), continuation lines joined."""
    lines: list[str] = []
    pending = ""
    for raw in (REPO / "Dockerfile").read_text().splitlines():
        stripped = raw.strip()
        if not pending and (not stripped or stripped.startswith("#")):
            continue
        if stripped.startswith("#"):
            continue
        pending += " " + stripped.removesuffix("\\").strip()
        if not stripped.endswith("\\"):
            lines.append(pending.strip())
            pending = ""
    stages: dict[str, list[tuple[str, str]]] = {}
    current: list[tuple[str, str]] | None = None
    for line in lines:
        keyword, _, rest = line.partition(" ")
        if keyword.upper() == "FROM":
            match = re.search(r"\bAS\s+(\S+)$", rest, re.IGNORECASE)
            assert match, f"every stage is named: {line}"
            current = stages.setdefault(match.group(1), [])
        if current is not None:
            current.append((keyword.upper(), rest.strip()))
    return stages


def instruction(stage: list[tuple[str, str]], keyword: str) -> list[str]:
    return [rest for kw, rest in stage if kw == keyword]


def settings_class(command: str) -> type[ServiceSettings]:
    """The settings class of ``vlacell <command>``: the ServiceSettings subclass with its env prefix, in the
    command's module or the ``settings`` module beside it."""
    if command not in COMMANDS:
        pytest.fail(f"'vlacell {command}' is not in vlacell.tools.cli.COMMANDS (has that service landed?)")
    module = COMMANDS[command].target.partition(":")[0]
    prefix = f"VLACELL_{command.upper().replace('-', '')}_"
    for name in (module, module.rpartition(".")[0] + ".settings"):
        try:
            candidates = vars(importlib.import_module(name)).values()
        except ModuleNotFoundError:
            continue
        for obj in candidates:
            if (
                isinstance(obj, type)
                and issubclass(obj, ServiceSettings)
                and obj.model_config.get("env_prefix") == prefix
            ):
                return obj
    pytest.fail(f"no ServiceSettings subclass with env_prefix {prefix!r} beside {module}")


#: where the compose files mount the secrets inside a container
SECRETS_MOUNT = "/run/secrets"


@functools.cache
def credentials_dir() -> Path:
    """A real credentials directory standing in for the containers' ``/run/secrets`` (the settings read it)."""
    directory = Path(tempfile.mkdtemp(prefix="vlacell-compose-secrets-"))
    init(directory)
    return directory


def build_settings(command: str, env: dict[str, str], monkeypatch: pytest.MonkeyPatch) -> ServiceSettings:
    """The service's settings from ``env``; paths under the secrets mount are read from
    :func:`credentials_dir` instead (``env`` is changed alike, so comparisons with it still hold)."""
    for key in list(os.environ):
        if key.startswith("VLACELL_"):
            monkeypatch.delenv(key)
    for key, value in env.items():
        if value.startswith(SECRETS_MOUNT):
            value = env[key] = str(credentials_dir()) + value.removeprefix(SECRETS_MOUNT)
        monkeypatch.setenv(key, value)
    return settings_class(command)()


def field_path(command: str, key: str) -> list[str] | None:
    """The settings field a ``VLACELL_*`` variable sets on ``command`` (None: not a vlacell variable)."""
    own = f"VLACELL_{command.upper()}_"
    if key.startswith(own):
        return key.removeprefix(own).lower().split("__")
    if key.startswith("VLACELL_"):
        path = key.removeprefix("VLACELL_").lower().split("__")
        assert path[0] in CELL_WIDE_FIELDS, (
            f"{key} is neither {own}* nor a cell-wide variable ({sorted(CELL_WIDE_FIELDS)})"
        )
        return path
    return None


def same(actual: Any, raw: str) -> bool:
    """Whether the setting's value is what the environment string says (a group: its JSON object's keys)."""
    if isinstance(actual, BaseModel) or dataclasses.is_dataclass(actual):
        given = json.loads(raw)
        return all(
            same(getattr(actual, k), json.dumps(v) if not isinstance(v, str) else v) for k, v in given.items()
        )
    if isinstance(actual, bool):
        return actual == (raw.strip().lower() in TRUE)
    if isinstance(actual, Enum):
        return str(actual.value).lower() == raw.lower()
    if isinstance(actual, int | float):
        return float(actual) == float(raw)
    if isinstance(actual, tuple | list):
        parsed = json.loads(raw) if raw.strip().startswith("[") else [p.strip() for p in raw.split(",")]
        return len(parsed) == len(actual) and all(
            same(a, str(p)) for a, p in zip(actual, parsed, strict=True)
        )
    return str(actual) == raw


def walk(settings: Any, path: list[str], key: str) -> Any:
    value = settings
    for part in path:
        if isinstance(value, BaseModel):
            names = set(type(value).model_fields)
        elif dataclasses.is_dataclass(value):
            names = {f.name for f in dataclasses.fields(value)}
        else:
            names = set()
        assert part in names, f"{key}: {type(value).__name__} has no field {part!r} (fields: {sorted(names)})"
        value = getattr(value, part)
    return value


def command_of(service: dict[str, Any]) -> list[str]:
    command = service.get("command")
    assert isinstance(command, list) and command, "give every vlacell service an explicit command list"
    return [str(c) for c in command]


# -- tests ---------------------------------------------------------------------------------------------------


def test_router_image_is_the_zenoh_version_of_the_services() -> None:
    router = load("compose.yaml")["services"]["router"]
    image, _, tag = router["image"].partition(":")
    assert image == "eclipse/zenoh"
    assert tag == importlib.metadata.version("eclipse-zenoh")


def test_router_config_is_the_generated_one_and_matches_its_health_check() -> None:
    router = load("compose.yaml")["services"]["router"]
    command = router["command"]
    path = command[command.index("-c") + 1]
    mounts = {interpolate(v).split(":")[1]: interpolate(v).split(":")[0] for v in router["volumes"]}
    assert mounts[path] == f"./secrets/{ROUTER_FILE}", "the router runs what `vlacell security init` wrote"
    config = zenoh.Config.from_file(str(credentials_dir() / ROUTER_FILE))  # raises on unknown keys
    assert json.loads(config.get_json("mode")) == "router"
    assert "tls/0.0.0.0:7447" in json.loads(config.get_json("listen"))["endpoints"]
    tls = json.loads(config.get_json("transport/link/tls"))
    assert tls["enable_mtls"] is True
    targets = {f"{SECRETS_MOUNT}/{m['target']}" for m in router["secrets"]}
    for key in ("root_ca_certificate", "listen_certificate", "listen_private_key"):
        assert tls[key] in targets, f"the router's {key} {tls[key]} is not mounted ({sorted(targets)})"
    assert json.loads(config.get_json("access_control/default_permission")) == "deny"
    assert any(p.endswith(":7447:7447") for p in router["ports"])
    rest = json.loads(config.get_json("plugins"))["rest"]["http_port"]
    test = router["healthcheck"]["test"]
    assert test[0] == "CMD" and f"http://{rest}/" in test[-1], (rest, test)
    assert rest.startswith("127.0.0.1:"), "the REST plugin must not listen beyond the container"


@pytest.mark.parametrize(("file", "name", "service"), SERVICES)
def test_command_exists_and_matches_the_image(file: str, name: str, service: dict[str, Any]) -> None:
    command = command_of(service)
    assert command[0] in COMMANDS, f"{file}:{name}: 'vlacell {command[0]}' is not a command"
    stages = dockerfile_stages()
    target = service["build"]["target"]
    assert target in stages, f"{file}:{name}: Dockerfile has no stage {target!r} (has {sorted(stages)})"
    assert service["build"]["context"] == ".." and service["build"].get("dockerfile", "Dockerfile") == (
        "Dockerfile"
    )
    stage = stages[target]
    assert [json.loads(e) for e in instruction(stage, "ENTRYPOINT")] == [["vlacell"]]
    assert "entrypoint" not in service
    cmd = json.loads(instruction(stage, "CMD")[-1])
    assert cmd[0] == command[0], f"{file}:{name}: the image's CMD runs another service"


#: the Dockerfile's service targets and the optional-dependency group each installs ("" = the core only)
TARGET_EXTRAS = {"camera": "camera", "policy": "policy", "robot": "robot", "recorder": "recorder",
                 "console": "console", "router": ""}  # fmt: skip


def test_dockerfile_targets_install_their_extra_as_a_non_root_user() -> None:
    stages = dockerfile_stages()
    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    targets = {s["build"]["target"] for _, _, s in vlacell_services()}
    router = load("compose.router.yaml")["services"]["router"]
    assert targets | {router["build"]["target"]} == set(TARGET_EXTRAS)
    for target, extra in TARGET_EXTRAS.items():
        stage = stages[target]
        assert instruction(stage, "USER") == ["vlacell"], target
        assert instruction(stage, "FROM") == [f"venv-{target} AS {target}"], "the venv's layers, shared"
        assert extra == "" or extra in extras, target
        *_, deps, project = instruction(stages[f"venv-{target}"], "RUN")  # robot: its apt-get first
        installer = "python3 /usr/local/lib/vlacell/image_install.py"
        assert deps.endswith(f"{installer} deps {extra or chr(34) * 2}"), (target, deps)
        assert "source=pyproject.toml" in deps and "from=wheel" not in deps, (
            "deps: a layer keyed by pyproject"
        )
        assert project.endswith(f"{installer} project {extra or chr(34) * 2}"), (target, project)
        assert "from=wheel" in project, target
        for run in (deps, project):
            assert "id=ca_bundle" in run and "type=cache,target=/root/.cache/pip" in run, target
    copy = instruction(stages["installer"], "COPY")
    assert copy == ["scripts/image_install.py /usr/local/lib/vlacell/image_install.py"]
    assert "useradd --system --uid 10001" in " ".join(instruction(stages["base"], "RUN"))
    assert re.search(r"^ARG PYTHON_IMAGE=python:3\.12-slim", (REPO / "Dockerfile").read_text(), re.MULTILINE)


def test_every_build_takes_the_selectable_base_and_the_ca_secret() -> None:
    """One build block for every image (compose.yaml's ``x-build``), the base and CA bundle selectable."""
    for file in (*FILES, "compose.router.yaml"):
        doc = load(file)
        for name, service in doc["services"].items():
            if "build" not in service:
                continue
            build = service["build"]
            assert build["args"]["PYTHON_IMAGE"] == "${VLACELL_PYTHON_IMAGE:-python:3.12-slim-bookworm}", name
            assert build["secrets"] == ["ca_bundle"], f"{file}:{name}"
            assert interpolate(service["image"]).endswith(":latest"), f"{file}:{name}: tag VLACELL_TAG"
            assert "${VLACELL_TAG:-latest}" in service["image"], f"{file}:{name}"
        if file != "compose.router.yaml":
            assert doc["secrets"]["ca_bundle"] == {"file": "${VLACELL_BUILD_CA_BUNDLE:-/dev/null}"}, file


def test_the_vlacell_router_takes_the_zenoh_routers_place(monkeypatch: pytest.MonkeyPatch) -> None:
    """compose.router.yaml: `vlacell router` listening with mutual TLS on the port the services connect to,
    the router's own key pair, healthy on its /healthz."""
    base = load("compose.yaml")["services"]["router"]
    router = load("compose.router.yaml")["services"]["router"]
    assert command_of(router) == ["router"] and router["build"]["target"] == "router"
    assert router["volumes"] is None, "!reset: the zenohd configuration is not mounted"
    env = environment(router)
    settings: Any = build_settings("router", env, monkeypatch)
    assert settings.bus.mode.value == "router" and settings.bus.listen == ("tls/0.0.0.0:7447",)
    assert settings.bus.credentials == credentials_dir()
    assert any(p.endswith(":7447:7447") for p in base["ports"]), "compose.yaml publishes the port"
    targets = {m if isinstance(m, str) else m["target"] for m in router["secrets"]}
    assert targets == {"http_token", "ca.pem", "router.pem", "router.key"}
    test = router["healthcheck"]["test"]
    assert test[:3] == ["CMD", "python", "-c"]
    assert f"http://127.0.0.1:{settings.http_port}/healthz" in test[3] and settings.http_host == "0.0.0.0"


def test_robot_image_has_the_egl_packages_of_the_setup_script() -> None:
    setup = (REPO / "scripts" / "setup.sh").read_text()
    match = re.search(r'egl_packages="([^"]+)"', setup)
    assert match
    stages = dockerfile_stages()
    # below the Python layers: not redone for a source change
    run = instruction(stages["venv-robot"], "RUN")[0]
    assert run.startswith("apt-get update") and "rm -rf /var/lib/apt/lists" in run, run
    assert all(package in run.split() for package in match.group(1).split()), (match.group(1), run)
    assert instruction(stages["robot"], "FROM") == ["venv-robot AS robot"]
    assert "MUJOCO_GL=egl" in " ".join(instruction(stages["robot"], "ENV"))


@pytest.mark.parametrize(("file", "name", "service"), SERVICES)
def test_every_vlacell_variable_is_a_settings_field_and_arrives(
    file: str, name: str, service: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    command = command_of(service)[0]
    env = environment(service)
    settings = build_settings(command, env, monkeypatch)
    for key, raw in env.items():
        path = field_path(command, key)
        if path is None:
            continue
        value = walk(settings, path, key)
        assert same(value, raw), f"{file}:{name}: {key}={raw!r} gave {path} = {value!r}"
    for expected in ("VLACELL_CELL", "VLACELL_BUS__MODE", "VLACELL_BUS__CONNECT"):
        assert expected in env, f"{file}:{name}: {expected} missing"
    assert settings.bus.mode.value == "client" and settings.bus.connect
    assert not settings.bus.multicast_scouting


@pytest.mark.parametrize(("file", "name", "service"), SERVICES)
def test_each_service_gets_the_ca_its_own_key_pair_and_the_token_only(
    file: str, name: str, service: dict[str, Any]
) -> None:
    identity = command_of(service)[0]
    env = environment(service)
    assert env["VLACELL_BUS__CREDENTIALS"] == SECRETS_MOUNT
    assert env["VLACELL_BUS__CONNECT"].startswith("tls/"), "every link beyond loopback is mutual TLS"
    mounted = {m if isinstance(m, str) else m["target"] for m in service["secrets"]}
    assert mounted == {"http_token", "ca.pem", f"{identity}.pem", f"{identity}.key"}, f"{file}:{name}"
    declared = load(file)["secrets"]
    for m in service["secrets"]:
        source = m if isinstance(m, str) else m["source"]
        target = m if isinstance(m, str) else m["target"]
        assert interpolate(declared[source]["file"]) == f"./secrets/{target}", (file, source)


def test_other_services_set_no_vlacell_variables() -> None:
    for file in FILES:
        for name, service in load(file)["services"].items():
            if "build" not in service:
                assert not [k for k in environment(service) if k.startswith("VLACELL_")], f"{file}:{name}"


@pytest.mark.parametrize(("file", "name", "service"), SERVICES)
def test_health_check_and_ports_are_the_configured_http_port(
    file: str, name: str, service: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    command = command_of(service)[0]
    settings = build_settings(command, environment(service), monkeypatch)
    test = service["healthcheck"]["test"]
    assert test[:3] == ["CMD", "python", "-c"], "python -c urllib: the images have no curl"
    match = re.search(r"http://127\.0\.0\.1:(\d+)/healthz", test[3])
    assert match, test
    assert int(match.group(1)) == settings.http_port
    published = [str(p) for p in service.get("ports", [])]
    for port in published:
        assert int(interpolate(port).rsplit(":", 1)[1]) == settings.http_port, port
    if published:
        assert settings.http_host == "0.0.0.0", "a published control plane must listen beyond loopback"
    else:
        assert service.get("network_mode") == "host", "unpublished control plane: host networking expected"


def test_health_check_command_fails_when_down_and_passes_when_up() -> None:
    class Ok(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200 if self.path == "/healthz" else 404)
            self.end_headers()

        def log_message(self, format: str, *args: Any) -> None:
            pass

    server = HTTPServer(("127.0.0.1", 0), Ok)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    port = server.server_address[1]
    codes = {re.sub(r"127\.0\.0\.1:\d+", f"127.0.0.1:{port}", s["healthcheck"]["test"][3])
             for _, _, s in vlacell_services()}  # fmt: skip
    try:
        for code in codes:
            assert subprocess.run([sys.executable, "-c", code], timeout=10).returncode == 0, code
    finally:
        server.shutdown()
        server.server_close()
    for code in codes:  # nothing listens on the port any more
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=10)
        assert result.returncode != 0, code


def test_dependencies_wait_for_health() -> None:
    for file in FILES:
        services = load(file)["services"]
        for name, service in services.items():
            for dep, spec in (service.get("depends_on") or {}).items():
                assert dep in services, f"{file}:{name} depends on unknown {dep}"
                assert spec["condition"] == "service_healthy", f"{file}:{name} -> {dep}"
                assert "healthcheck" in services[dep], f"{file}: {dep} has no health check"
            if "build" in service and file == "compose.yaml":
                assert "router" in (service.get("depends_on") or {}), f"{name} must wait for the router"


def test_policy_reserves_an_nvidia_gpu_and_the_cpu_override_drops_it() -> None:
    policy = load("compose.yaml")["services"]["policy"]
    devices = policy["deploy"]["resources"]["reservations"]["devices"]
    assert any(d.get("driver") == "nvidia" and "gpu" in d.get("capabilities", []) for d in devices)
    assert load("compose.cpu.yaml")["services"]["policy"] == {"deploy": None}  # !reset


def test_real_profile_runs_the_ur_backend_and_fails_without_its_host(monkeypatch: pytest.MonkeyPatch) -> None:
    services = load("compose.yaml")["services"]
    real = {name: s for name, s in services.items() if "real" in s.get("profiles", [])}
    assert list(real) == ["robot-real"]
    robot_real = real["robot-real"]
    assert command_of(robot_real)[0] == "robot" and robot_real["restart"] == "no"
    settings: Any = build_settings("robot", environment(robot_real), monkeypatch)
    assert settings.backend.type == "ur_rtde" and settings.backend.host == DEPLOYER["VLACELL_UR_HOST"]
    assert "${VLACELL_UR_HOST" in robot_real["environment"]["VLACELL_ROBOT_BACKEND__HOST"]
    env = environment(robot_real) | {"VLACELL_ROBOT_BACKEND__HOST": ""}  # the variable unset
    with pytest.raises(ValueError, match="host"):
        build_settings("robot", env, monkeypatch)
    twin: Any = build_settings("robot", environment(services["robot"]), monkeypatch)
    assert twin.backend.type == "mujoco" and "profiles" not in services["robot"]


def test_recorder_writes_into_its_named_volume(monkeypatch: pytest.MonkeyPatch) -> None:
    doc = load("compose.yaml")
    recorder = doc["services"]["recorder"]
    mounts = dict(str(v).split(":")[:2] for v in recorder["volumes"])
    assert "recordings" in mounts and "recordings" in doc["volumes"]
    settings: Any = build_settings("recorder", environment(recorder), monkeypatch)
    assert str(settings.recordings_dir) == mounts["recordings"]
    stage = " ".join(instruction(dockerfile_stages()["recorder"], "RUN"))
    assert f"chown -R vlacell:vlacell {Path(mounts['recordings']).parent}" in stage  # the volume's owner


def test_camera_configuration_files_exist() -> None:
    stage = " ".join(instruction(dockerfile_stages()["camera"], "COPY"))
    assert "services/camera/vlacell/camera/examples/ /etc/vlacell/camera/" in stage
    for file, _name, service in vlacell_services():
        path = environment(service).get("VLACELL_CAMERA_CONFIG_FILE")
        if path is None:
            continue
        mounted = {
            interpolate(v).split(":")[1]: interpolate(v).split(":")[0] for v in service.get("volumes", [])
        }
        host = (
            DEPLOY / mounted[path]
            if path in mounted
            else REPO / "services/camera/vlacell/camera/examples" / Path(path).name
        )
        assert host.resolve().is_file(), f"{file}: {path} -> {host}"


def test_every_interpolated_variable_is_documented() -> None:
    readme = (DEPLOY / "README.md").read_text()
    names = set().union(*(variables((DEPLOY / f).read_text()) for f in FILES))
    missing = sorted(n for n in names if n not in readme)
    assert not missing, f"document these in deploy/README.md: {missing}"


def _compose_major(argv: list[str]) -> int | None:
    """The major version a compose command reports (``version --short``: ``2.26.1``, ``v2.26.1`` or ``1.29.2``)."""
    out = subprocess.run(
        [*argv, "version", "--short"], capture_output=True, text=True, timeout=30, check=False
    )
    match = re.match(r"v?(\d+)\.", out.stdout.strip())
    return int(match.group(1)) if out.returncode == 0 and match else None


def _docker_compose() -> tuple[list[str] | None, str]:
    """A Compose v2 command (the plugin, or a standalone v2 binary), or None with the reason there is none.

    Compose 1.x (Debian 12's Python ``docker-compose``) rejects the modern specification these files use
    (``!reset``, ``include``...): its failure would say nothing about the files, so it does not count."""
    candidates: list[list[str]] = []
    if docker := shutil.which("docker"):
        candidates.append([docker, "compose"])
    if legacy := shutil.which("docker-compose"):
        candidates.append([legacy])
    found = []
    for argv in candidates:
        major = _compose_major(argv)
        if major is not None and major >= 2:
            return argv, ""
        if major is not None:
            found.append(f"{' '.join(argv)} is Compose {major}.x")
    if found:
        return None, "Compose v2 is not installed (" + "; ".join(found) + ", which rejects the modern spec)"
    client = " (a docker client is, without it)" if shutil.which("docker") else " (no docker client either)"
    return None, "the docker compose plugin is not installed" + client


@pytest.mark.parametrize(
    "files",
    [
        ("compose.yaml",),
        ("compose.yaml", "compose.cpu.yaml"),
        ("compose.yaml", "compose.cpu.yaml", "compose.router.yaml"),
        ("compose.edge.yaml",),
    ],
    ids=str,
)
def test_docker_compose_config_accepts_the_files(files: tuple[str, ...]) -> None:
    compose, reason = _docker_compose()
    if compose is None:
        pytest.skip(reason)
    argv = [
        *compose,
        *(a for f in files for a in ("-f", str(DEPLOY / f))),
        "--profile",
        "real",
        "config",
        "-q",
    ]
    env = {k: v for k, v in os.environ.items() if not k.startswith(("VLACELL_", "COMPOSE_"))} | DEPLOYER
    result = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=60)
    assert result.returncode == 0, result.stderr


def test_compose_v1_is_not_taken_for_v2(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Debian 12's Compose 1.29 on the PATH (and no plugin) skips the check with the reason; a v2 binary runs it."""
    fake = tmp_path / "docker-compose"
    fake.write_text('#!/bin/sh\n[ "$1" = version ] && echo 1.29.2\n')
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", str(tmp_path))
    compose, reason = _docker_compose()
    assert compose is None and "Compose 1.x" in reason and "modern spec" in reason
    fake.write_text('#!/bin/sh\n[ "$1" = version ] && echo v2.26.1\n')
    compose, reason = _docker_compose()
    assert compose == [str(fake)] and reason == ""
