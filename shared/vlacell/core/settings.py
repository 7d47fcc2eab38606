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
    """How this process joins the Zenoh network.

    - ``listen`` / ``connect``: Zenoh endpoints such as ``tcp/127.0.0.1:7447`` or ``unixsock-stream/<path>``.
    - ``multicast_scouting``: discover peers by UDP multicast (off for hermetic tests and routed deployments).
    - ``shared_memory``: let large payloads between processes on one host travel through shared memory.
    - ``lossless_block_timeout_ms``: how long a full lossless queue may hold back Zenoh's delivery thread before
      the message is counted as dropped and logged as an error.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: ZenohMode = ZenohMode.PEER
    listen: Annotated[tuple[str, ...], NoDecode] = ()
    connect: Annotated[tuple[str, ...], NoDecode] = ()
    multicast_scouting: bool = True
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
    def _check_client(self) -> Self:
        if self.config_file:
            try:  # read the file now: a missing file or a conflict is a settings error, not a crash at start
                self.zenoh_config()
            except zenoh.ZError as exc:
                raise ValueError(f"bus.config_file {self.config_file}: Zenoh refuses it: {exc}") from exc
            return self
        if self.mode is ZenohMode.CLIENT and not self.connect and not self.multicast_scouting:
            raise ValueError("client mode needs a router to connect to: set bus.connect or enable scouting")
        return self

    def zenoh_config(self) -> zenoh.Config:
        """Build the Zenoh configuration. Raises ``zenoh.ZError`` if Zenoh refuses a value, and
        :class:`BusConfigConflict` when a setting given explicitly contradicts the ``config_file``.

        With a ``config_file``, the file is the base and is never silently overridden: a key the file sets (to
        anything but Zenoh's own default) keeps the file's value unless this setting was given explicitly (on
        the command line, in the environment, in code) with the same value; a setting given explicitly with
        another value is a conflict. Keys the file leaves alone get these settings (defaults included)."""
        if not self.config_file:
            config = zenoh.Config()
            for key, value in self._zenoh_values().items():
                if value is not None:
                    config.insert_json5(key, json.dumps(value))
            return config
        config = zenoh.Config.from_file(self.config_file)
        defaults = zenoh.Config()
        for key, value in self._zenoh_values().items():
            field = _ZENOH_FIELDS[key]
            in_file = json.loads(config.get_json(key))
            file_sets = in_file != json.loads(defaults.get_json(key))
            explicit = field in self.model_fields_set
            if file_sets and explicit and in_file != value:
                raise BusConfigConflict(
                    f"bus.{field} = {json.dumps(value)} contradicts {key} = {json.dumps(in_file)} in "
                    f"{self.config_file}: drop one of them"
                )
            if not file_sets and value is not None:
                config.insert_json5(key, json.dumps(value))
        return config

    def _zenoh_values(self) -> dict[str, Any]:
        """The Zenoh keys these settings decide, with their values (None: leave Zenoh's default)."""
        return {
            "mode": self.mode.value,
            "listen/endpoints": list(self.listen) or None,
            "connect/endpoints": list(self.connect) or None,
            "scouting/multicast/enabled": self.multicast_scouting,
            "transport/shared_memory/enabled": self.shared_memory,
        }


class BusConfigConflict(ValueError):
    """A bus setting given explicitly contradicts the Zenoh config file (the message names both)."""


#: Zenoh key -> the :class:`BusSettings` field that decides it
_ZENOH_FIELDS = {
    "mode": "mode",
    "listen/endpoints": "listen",
    "connect/endpoints": "connect",
    "scouting/multicast/enabled": "multicast_scouting",
    "transport/shared_memory/enabled": "shared_memory",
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
