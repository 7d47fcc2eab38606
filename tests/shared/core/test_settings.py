"""Settings: environment and command line, cell-wide variables, validation with a reason."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pydantic import ValidationError
from pydantic_settings import SettingsConfigDict

from vlacell.core.settings import BusSettings, ServiceSettings, ZenohMode, load_settings


class DemoSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="VLACELL_DEMO_")

    rate_hz: float = 30.0


def test_defaults() -> None:
    s = DemoSettings()
    assert s.cell == "default" and s.bus.mode is ZenohMode.PEER and s.rate_hz == 30.0


def test_precedence_cli_over_service_env_over_cell_env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VLACELL_CELL", "cellwide")
    monkeypatch.setenv("VLACELL_HTTP_PORT", "1111")  # not a cell-wide field: must be ignored
    monkeypatch.setenv("VLACELL_DEMO_HTTP_PORT", "2222")
    monkeypatch.setenv("VLACELL_BUS__CONNECT", "tcp/10.0.0.2:7447,tcp/10.0.0.3:7447")
    monkeypatch.setenv("VLACELL_BUS__INSECURE", "true")  # plain links beyond loopback: explicitly
    monkeypatch.setenv("VLACELL_DEMO_RATE_HZ", "15")
    s = DemoSettings()
    assert (s.cell, s.http_port, s.rate_hz) == ("cellwide", 2222, 15.0)
    assert s.bus.connect == ("tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447")
    monkeypatch.setenv("VLACELL_DEMO_CELL", "mine")
    assert DemoSettings().cell == "mine"
    s = load_settings(DemoSettings, ["--cell", "fromcli", "--rate-hz", "60", "--bus.mode", "client"], "demo")
    assert (s.cell, s.rate_hz, s.bus.mode, s.http_port) == ("fromcli", 60.0, ZenohMode.CLIENT, 2222)


def test_endpoint_lists_accept_json_and_commas(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VLACELL_DEMO_BUS__LISTEN", json.dumps(["tcp/127.0.0.1:7447"]))
    assert DemoSettings().bus.listen == ("tcp/127.0.0.1:7447",)


@pytest.mark.parametrize(
    ("fields", "error"),
    [
        ({"connect": ("localhost:7447",)}, "must look like <protocol>/<address>"),
        ({"mode": "client", "multicast_scouting": False}, "client mode needs a router"),
        ({"mode": "satellite"}, "mode"),
        ({"lossless_block_timeout_ms": 0}, "greater than 0"),
    ],
)
def test_bus_settings_are_validated(fields: dict[str, object], error: str) -> None:
    with pytest.raises(ValidationError, match=error):
        BusSettings(**fields)


@pytest.mark.parametrize(("field", "value"), [("cell", "a/b"), ("log_level", "LOUD"), ("http_port", 70000)])
def test_service_settings_are_validated(field: str, value: object) -> None:
    with pytest.raises(ValidationError):
        DemoSettings(**{field: value})  # type: ignore[arg-type]


def test_bad_cli_value_exits_with_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        load_settings(DemoSettings, ["--rate-hz", "fast"], "demo")
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "demo: invalid settings" in err and "rate_hz: Input should be a valid number" in err


def test_zenoh_config_reflects_settings() -> None:
    bus = BusSettings(mode=ZenohMode.CLIENT, connect=("tcp/127.0.0.1:7447",), multicast_scouting=False)
    config = bus.zenoh_config()
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False


HARDENED = """{
  mode: "client",
  connect: { endpoints: ["tcp/127.0.0.1:7447"] },
  scouting: { multicast: { enabled: false } },
  transport: { shared_memory: { enabled: false } },
}"""


def test_a_zenoh_file_s_client_mode_and_disabled_multicast_survive_loading(tmp_path: Path) -> None:
    path = tmp_path / "hardened.json5"
    path.write_text(HARDENED)
    config = BusSettings(config_file=str(path)).zenoh_config()  # the defaults (peer, multicast on) do not win
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("transport/shared_memory/enabled")) is False
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    same = BusSettings(config_file=str(path), mode=ZenohMode.CLIENT, multicast_scouting=False)
    assert json.loads(same.zenoh_config().get_json("mode")) == "client", "explicit and equal: fine"
    plain = tmp_path / "plain.json5"
    plain.write_text("{}")
    filled = BusSettings(config_file=str(plain), multicast_scouting=False).zenoh_config()
    assert json.loads(filled.get_json("scouting/multicast/enabled")) is False, "a key the file leaves: ours"


@pytest.mark.parametrize(
    ("explicit", "message"),
    [
        ({"mode": ZenohMode.PEER}, r'bus.mode = "peer" contradicts mode = "client"'),
        (
            {"multicast_scouting": True},
            r"bus.multicast_scouting = true contradicts scouting/multicast/enabled",
        ),
        ({"connect": ("tcp/10.0.0.9:7447",)}, r"bus.connect = \["),
    ],
    ids=["mode", "multicast", "connect"],
)
def test_an_explicit_setting_that_contradicts_the_file_is_an_error(
    tmp_path: Path, explicit: dict[str, object], message: str
) -> None:
    path = tmp_path / "hardened.json5"
    path.write_text(HARDENED)
    with pytest.raises(ValidationError, match=message):
        BusSettings(config_file=str(path), **explicit)


def test_a_missing_zenoh_file_is_a_settings_error(tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="Zenoh refuses it"):
        BusSettings(config_file=str(tmp_path / "nope.json5"))
