"""Settings shared by every service: the Zenoh session, the HTTP control plane and logging.

Each service has exactly one settings class deriving from :class:`ServiceSettings` with its own environment
prefix (``VLACELL_<SERVICE>_``); nested fields use ``__`` in environment names
(``VLACELL_ROBOT_BUS__CONNECT='["tcp/10.0.0.2:7447"]'``) and dots on the command line
(``--bus.connect tcp/10.0.0.2:7447``). :func:`load_settings` is the only place that reads either.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, Self

import zenoh
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SecretStr,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_settings import (
    BaseSettings,
    EnvSettingsSource,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

from vlacell.contracts.topics import validate_cell


class ZenohMode(StrEnum):
    """Zenoh session role: a peer meshes with other peers, a client goes through a router, a router routes."""

    PEER = "peer"
    CLIENT = "client"
    ROUTER = "router"


class BusSettings(BaseModel):
    """How this process joins the Zenoh network. Safe by default: see :mod:`vlacell.core.netpolicy`.

    - ``listen`` / ``connect``: Zenoh endpoints such as ``tcp/127.0.0.1:7447``, ``tls/10.0.0.2:7447`` or
      ``unixsock-stream/<path>``. No ``listen``: a peer listens on loopback (an ephemeral port; a router on
      ``listen_port``), or on every interface with ``network``.
    - ``network``: the one setting that opens this process to the network: the default listener moves from
      loopback to every interface and multicast scouting comes on. It needs ``credentials``.
    - ``credentials``: a directory made by ``vlacell security init``: the cell's CA (``ca.pem``) and this
      identity's certificate and key (``<identity>.pem``, ``<identity>.key``). Every default endpoint is then
      ``tls/`` with mutual authentication, and a router or peer filters every link by the table's access
      control (:mod:`vlacell.core.acl`).
    - ``identity``: whose certificate to present (default: the service's or tool's own name).
    - ``insecure``: allow plain (unauthenticated) links beyond loopback: only on an isolated network you trust,
      since any host that reaches them can command the arm.
    - ``multicast_scouting``: discover peers by UDP multicast (default: on only with ``network``).
    - ``shared_memory``: let large payloads between processes on one host travel through shared memory.
    - ``lossless_block_timeout_ms``: how long a full lossless queue may hold back Zenoh's delivery thread before
      the message is counted as dropped and logged as an error.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: ZenohMode = ZenohMode.PEER
    listen: Annotated[tuple[str, ...], NoDecode] = ()
    connect: Annotated[tuple[str, ...], NoDecode] = ()
    listen_port: int = Field(default=0, ge=0, le=65535, description="port of the default listener (0: any)")
    network: bool = Field(
        default=False, description="listen on every interface and scout (needs credentials)"
    )
    credentials: Path | None = Field(
        default=None, description="a `vlacell security init` directory: mTLS + ACL"
    )
    identity: str | None = Field(default=None, description="certificate to present (default: own name)")
    insecure: bool = Field(
        default=False, description="allow plain links beyond loopback (trusted network only)"
    )
    multicast_scouting: bool = Field(
        default=False, description="discover peers by multicast (on with network)"
    )
    shared_memory: bool = True
    lossless_block_timeout_ms: int = Field(default=1000, gt=0, le=60_000)
    config_file: str | None = Field(default=None, description="a Zenoh JSON5 config file applied first")

    @field_validator("listen", "connect", mode="before")
    @classmethod
    def _split(cls, value: Any) -> Any:
        """Accept a comma-separated string or a JSON list as well as a list (environment variables)."""
        if isinstance(value, str) and value.strip().startswith("["):
            return tuple(json.loads(value))
        if isinstance(value, str):
            return tuple(part.strip() for part in value.split(",") if part.strip())
        return value

    @field_validator("listen", "connect")
    @classmethod
    def _check_endpoints(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for endpoint in value:
            proto, sep, address = endpoint.partition("/")
            if not sep or not proto or not address:
                raise ValueError(
                    f"endpoint {endpoint!r} must look like <protocol>/<address>, e.g. tcp/127.0.0.1:7447"
                )
        return value

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.credentials is not None:
            problem = credentials_problem(self.credentials, self.identity)
            if problem:
                raise ValueError(problem)
        if not self.config_file and self.mode is ZenohMode.CLIENT and not self.connect and not self.scouting:
            raise ValueError("client mode needs a router to connect to: set bus.connect or enable scouting")
        try:  # build it now: a missing file, a conflict or an exposure is a settings error, not a crash at start
            self.zenoh_config(identity=self.identity, cell=None, check_files=False)
        except zenoh.ZError as exc:
            raise ValueError(f"bus.config_file {self.config_file}: Zenoh refuses it: {exc}") from exc
        return self

    @property
    def scouting(self) -> bool:
        """Whether multicast scouting is on (explicitly, or because ``network`` is)."""
        if "multicast_scouting" in self.model_fields_set:
            return self.multicast_scouting
        return self.network

    @property
    def secured(self) -> bool:
        """Whether links use this cell's mutually authenticated TLS (``credentials`` is set)."""
        return self.credentials is not None

    def default_listen(self) -> tuple[str, ...]:
        """The listener when ``listen`` is empty: none for a client; loopback (every interface with ``network``),
        ``tls/`` with credentials, on ``listen_port``."""
        if self.listen or self.mode is ZenohMode.CLIENT:
            return self.listen
        proto = "tls" if self.secured else "tcp"
        host = "[::]" if self.network else "127.0.0.1"
        return (f"{proto}/{host}:{self.listen_port}",)

    def zenoh_config(
        self, *, identity: str | None = None, cell: str | None = None, check_files: bool = True
    ) -> zenoh.Config:
        """Build the Zenoh configuration for ``identity`` (the certificate presented with ``credentials``) in
        ``cell`` (the access control a router or peer enforces; ``None``: none).

        Raises ``zenoh.ZError`` if Zenoh refuses a value, :class:`BusConfigConflict` when a setting given
        explicitly contradicts the ``config_file``, :class:`BusExposureError` for a link that would be open to
        the network unauthenticated, and ``ValueError`` for missing credential files (``check_files``).

        With a ``config_file``, the file is the base and is never silently overridden: a key the file sets (to
        anything but Zenoh's own default) keeps the file's value unless this setting was given explicitly (on
        the command line, in the environment, in code) with the same value; a setting given explicitly with
        another value is a conflict. Keys the file leaves alone get these settings (defaults included)."""
        from vlacell.core import netpolicy

        identity = identity or self.identity
        values = self._zenoh_values(identity, cell, check_files)
        if not self.config_file:
            config = zenoh.Config()
            for key, value in values.items():
                if value is not None:
                    config.insert_json5(key, json.dumps(value))
        else:
            config = zenoh.Config.from_file(self.config_file)
            defaults = zenoh.Config()
            for key, value in values.items():
                field = _ZENOH_FIELDS.get(key)
                in_file = json.loads(config.get_json(key))
                file_sets = in_file != json.loads(defaults.get_json(key))
                explicit = field is not None and field in self.model_fields_set
                if file_sets and explicit and in_file != value:
                    raise BusConfigConflict(
                        f"bus.{field} = {json.dumps(value)} contradicts {key} = {json.dumps(in_file)} in "
                        f"{self.config_file}: drop one of them"
                    )
                if file_sets and field is None and value is not None and in_file != value:
                    raise BusConfigConflict(
                        f"bus.credentials sets {key}, which {self.config_file} sets otherwise: drop one of them"
                    )
                if not file_sets and value is not None:
                    config.insert_json5(key, json.dumps(value))
        problem = netpolicy.exposure_problem(config, insecure=self.insecure)
        if problem:
            raise BusExposureError(problem)
        return config

    def _zenoh_values(self, identity: str | None, cell: str | None, check_files: bool) -> dict[str, Any]:
        """The Zenoh keys these settings decide, with their values (None: leave Zenoh's default)."""
        values: dict[str, Any] = {
            "mode": self.mode.value,
            "listen/endpoints": list(self.default_listen()) or None,
            "connect/endpoints": list(self.connect) or None,
            "scouting/multicast/enabled": self.scouting,
            "transport/shared_memory/enabled": self.shared_memory,
        }
        if self.credentials is not None:  # without an identity (validating settings): the files are not read
            values["transport/link/tls"] = tls_values(
                self.credentials, identity or "identity", check_files=check_files and identity is not None
            )
            if cell is not None and self.mode is not ZenohMode.CLIENT:
                from vlacell.core.acl import access_control

                values["access_control"] = access_control(cell)
        return values


class BusConfigConflict(ValueError):
    """A bus setting given explicitly contradicts the Zenoh config file (the message names both)."""


class BusExposureError(ValueError):
    """A link would be open beyond loopback without authentication (the message says how to secure it)."""


#: Zenoh key -> the :class:`BusSettings` field that decides it
_ZENOH_FIELDS = {
    "mode": "mode",
    "listen/endpoints": "listen",
    "connect/endpoints": "connect",
    "scouting/multicast/enabled": "multicast_scouting",
    "transport/shared_memory/enabled": "shared_memory",
}

#: the CA certificate in a credentials directory
CA_FILE = "ca.pem"


def credential_paths(directory: Path, identity: str) -> tuple[Path, Path, Path]:
    """(CA certificate, ``identity``'s certificate, its private key) in a credentials directory."""
    return directory / CA_FILE, directory / f"{identity}.pem", directory / f"{identity}.key"


def credentials_problem(directory: Path, identity: str | None) -> str | None:
    """Why ``directory`` cannot serve as credentials (missing CA, or ``identity``'s files), or None."""
    if not (directory / CA_FILE).is_file():
        return (
            f"bus.credentials {directory}: no {CA_FILE} there (make the cell's credentials with "
            f"`vlacell security init {directory}`)"
        )
    if identity is not None:
        for path in credential_paths(directory, identity)[1:]:
            if not path.is_file():
                return f"bus.credentials {directory}: no {path.name} for identity {identity!r}"
    return None


def tls_values(directory: Path, identity: str, *, check_files: bool = True) -> dict[str, Any]:
    """Zenoh's ``transport/link/tls`` for ``identity``: the cell CA as the only root, this identity's key pair on
    both listeners and connectors, mutual authentication, server names verified. Raises ``ValueError`` when a
    file is missing (``check_files``)."""
    if check_files:
        problem = credentials_problem(directory, identity)
        if problem:
            raise ValueError(problem)
    ca, cert, key = (str(p.resolve()) for p in credential_paths(directory, identity))
    return {
        "root_ca_certificate": ca,
        "listen_certificate": cert,
        "listen_private_key": key,
        "connect_certificate": cert,
        "connect_private_key": key,
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }


class ClockSource(StrEnum):
    """Whose time the service runs on: the cell's clock on the bus when there is one (``auto``: the twin's
    simulated time once ``cell.clock`` ticks, the host's until then and on a real cell), the cell's clock only
    (``cell``: not ready without it), or the host's only (``system``). See :mod:`vlacell.core.cellclock`."""

    AUTO = "auto"
    SYSTEM = "system"
    CELL = "cell"


class LogFormat(StrEnum):
    """``json``: one JSON object per line (for log shippers); ``text``: human-readable."""

    JSON = "json"
    TEXT = "text"


#: Fields every service also reads from the cell-wide ``VLACELL_*`` variables (below its own prefix).
CELL_WIDE_FIELDS: frozenset[str] = frozenset(
    {"cell", "bus", "clock", "log_level", "log_format", "http_token", "http_token_file"}
)


class _CellWideEnv(EnvSettingsSource):
    """``VLACELL_CELL``, ``VLACELL_BUS__*``, ``VLACELL_CLOCK``, ``VLACELL_LOG_*``: one value for every service of a
    host."""

    def __init__(self, settings_cls: type[BaseSettings]) -> None:
        super().__init__(settings_cls, env_prefix="VLACELL_", env_nested_delimiter="__")

    def __call__(self) -> dict[str, Any]:
        return {k: v for k, v in super().__call__().items() if k in CELL_WIDE_FIELDS}


class ServiceSettings(BaseSettings):
    """Settings every service has. Subclass per service and set ``env_prefix`` (``VLACELL_<SERVICE>_``).

    Precedence, highest first: command line, ``VLACELL_<SERVICE>_*``, cell-wide ``VLACELL_*`` (only the
    fields in :data:`CELL_WIDE_FIELDS`), defaults.
    """

    model_config = SettingsConfigDict(
        env_prefix="VLACELL_",
        env_nested_delimiter="__",
        extra="forbid",
        frozen=True,
    )

    cell: str = Field(default="default", description="cell name: prefixes every key expression")
    instance: str = Field(default="", description="instance name in liveliness tokens (default: Zenoh id)")
    bus: BusSettings = BusSettings()
    clock: ClockSource = Field(
        default=ClockSource.AUTO,
        description="auto: the twin's simulated time from the bus when it ticks, else the host's; cell: the "
        "twin's only (use_sim_time); system: the host's only",
    )
    http_host: str = "127.0.0.1"
    http_port: int = Field(default=8000, ge=0, le=65535, description="0 = pick a free port")
    http_token: SecretStr | None = Field(
        default=None, description="bearer token for every mutating route (VLACELL_HTTP_TOKEN: the whole cell)"
    )
    http_token_file: Path | None = Field(
        default=None, description="a file whose first line is the token (wins over http_token)"
    )
    log_level: str = "INFO"
    log_format: LogFormat = LogFormat.TEXT
    shutdown_timeout_ms: int = Field(default=1500, gt=0, description="bound on the graceful stop")

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        return (init_settings, env_settings, _CellWideEnv(settings_cls), file_secret_settings)

    @field_validator("cell")
    @classmethod
    def _check_cell(cls, value: str) -> str:
        return validate_cell(value)

    @field_validator("log_level")
    @classmethod
    def _check_level(cls, value: str) -> str:
        level = value.upper()
        if level not in {"DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"}:
            raise ValueError(f"unknown log level {value!r}")
        return level

    def token(self) -> str | None:
        """The control plane's bearer token (file first), None when none is configured. Raises
        :class:`~vlacell.core.auth.TokenError` for an unreadable or empty file or a short token."""
        from vlacell.core.auth import read_token

        value = self.http_token.get_secret_value() if self.http_token is not None else None
        return read_token(value, self.http_token_file)


def load_settings[S: BaseSettings](cls: type[S], argv: Sequence[str] | None, prog: str) -> S:
    """Build ``cls`` from the environment, then the command line (``argv``; ``None`` = environment only).

    ``--help`` prints every setting with its environment variable. An unknown option or a bad value exits
    with status 2 after writing each reason (setting name and what is wrong with it) to stderr.
    """
    try:
        if argv is None:
            return cls()
        return cls(
            _cli_parse_args=list(argv),
            _cli_prog_name=prog,
            _cli_kebab_case=True,
            _cli_implicit_flags=True,
            _cli_show_env_vars=True,
        )
    except ValidationError as exc:
        lines = [f"{prog}: invalid settings:"]
        for error in exc.errors():
            where = ".".join(str(part) for part in error["loc"]) or "(settings)"
            lines.append(f"  {where}: {error['msg']} (got {error.get('input')!r})")
        sys.stderr.write("\n".join(lines) + "\n")
        raise SystemExit(2) from exc
