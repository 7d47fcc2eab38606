"""The named-backend registry shared by robot backends, camera sources and policy runners."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import pytest
from pydantic import BaseModel, ValidationError

from vlacell.core.registry import Registry, UnknownNameError

REGISTRY: Registry[Any, Callable[[Any], str]] = Registry(
    "widget", {"lazy": "tests.shared.core.registry_plugin"}
)


@REGISTRY.register("plain", lambda config: f"plain {config.size_mm}")
class PlainConfig(BaseModel):
    type: Literal["plain"] = "plain"
    size_mm: float = 1.0


def test_parse_builds_the_named_config_and_the_factory_builds_the_thing() -> None:
    config = REGISTRY.parse({"type": "plain", "size_mm": 2.5})
    assert isinstance(config, PlainConfig) and REGISTRY.factory(config)(config) == "plain 2.5"
    assert REGISTRY.parse(config) is config


def test_builtins_are_imported_on_first_use() -> None:
    config = REGISTRY.parse({"type": "lazy"})
    assert type(config).__name__ == "LazyConfig" and REGISTRY.factory(config)(config) == "built lazy"


def test_unknown_names_and_bad_values_give_clear_errors() -> None:
    with pytest.raises(UnknownNameError, match=r"unknown widget 'gizmo' \(known: lazy, plain\)"):
        REGISTRY.parse({"type": "gizmo"})
    with pytest.raises(ValueError, match="mapping with a 'type'"):
        REGISTRY.parse({"size_mm": 1})
    with pytest.raises(ValidationError):
        REGISTRY.parse({"type": "plain", "size_mm": "big"})


def test_a_name_cannot_be_taken_twice() -> None:
    with pytest.raises(ValueError, match="already registered"):

        @REGISTRY.register("plain", lambda config: "")
        class Other(BaseModel):
            type: Literal["plain"] = "plain"


def test_factory_refuses_a_config_of_another_class() -> None:
    class Fake(BaseModel):
        type: str = "plain"

    with pytest.raises(TypeError, match="needs a PlainConfig"):
        REGISTRY.factory(Fake())
