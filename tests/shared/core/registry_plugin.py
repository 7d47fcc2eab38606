"""A module that registers a config into the test registry on import (exercises lazy built-ins)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel

from tests.shared.core.test_registry import REGISTRY


@REGISTRY.register("lazy", lambda config: f"built {config.type}")
class LazyConfig(BaseModel):
    type: Literal["lazy"] = "lazy"
