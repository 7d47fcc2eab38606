"""A registry of named backends: one config class and one factory per name, built-ins imported on first use.

Used for robot backends, camera sources and policy runners, in the manner of LeRobot's
``CameraConfig.register_subclass``: the config class carries its name in a ``type`` field, a decorator on the
config class registers it with the factory that builds the implementation, and :meth:`Registry.parse` turns a
mapping from settings (environment, command line, YAML) into the right config class. Unknown names raise
:class:`UnknownNameError` listing what is known. Registration happens at import time (module level); lookups
are read-only afterwards and safe from any thread.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

from pydantic import BaseModel


class UnknownNameError(ValueError):
    """No entry is registered under the requested name."""


class Registry[C: BaseModel, F]:
    """Name -> (config class, factory). ``kind`` names the registry in error messages ("robot backend")."""

    def __init__(
        self, kind: str, builtins: Mapping[str, str], error: type[UnknownNameError] = UnknownNameError
    ):
        self.kind = kind
        self._builtins = dict(builtins)
        self._entries: dict[str, tuple[type[C], F]] = {}
        self._error = error

    def register[T: type[BaseModel]](self, name: str, factory: F) -> Callable[[T], T]:
        """Class decorator for a config class. Raises ``ValueError`` if ``name`` belongs to another class."""

        def decorate(cls: T) -> T:
            existing = self._entries.get(name)
            if existing is not None and existing[0] is not cls:
                raise ValueError(f"{self.kind} {name!r} is already registered by {existing[0].__qualname__}")
            self._entries[name] = (cls, factory)  # type: ignore[assignment]
            return cls

        return decorate

    def names(self) -> list[str]:
        """Registered and built-in names."""
        return sorted(set(self._entries) | set(self._builtins))

    def entry(self, name: str) -> tuple[type[C], F]:
        """Config class and factory of ``name``, importing a built-in on first use.

        Raises the registry's :class:`UnknownNameError`; ``ImportError`` if a built-in's optional dependency is
        missing (install the extra that provides it).
        """
        if name not in self._entries and name in self._builtins:
            importlib.import_module(self._builtins[name])
        try:
            return self._entries[name]
        except KeyError:
            raise self._error(f"unknown {self.kind} {name!r} (known: {', '.join(self.names())})") from None

    def parse(self, value: Any) -> C:
        """The config named by ``value["type"]`` (or ``value`` itself if already a config).

        Raises ``ValueError`` for a value without a type, the registry's :class:`UnknownNameError`, or pydantic's
        ``ValidationError``.
        """
        if isinstance(value, BaseModel) and hasattr(value, "type"):
            return value  # type: ignore[return-value]
        if not isinstance(value, dict) or "type" not in value:
            raise ValueError(f"a {self.kind} config is a mapping with a 'type' ({', '.join(self.names())})")
        return self.entry(str(value["type"]))[0].model_validate(value)

    def factory(self, config: C) -> F:
        """The factory registered for ``config``'s type. Raises ``TypeError`` for a config of the wrong class."""
        name = str(getattr(config, "type", ""))
        cls, factory = self.entry(name)
        if not isinstance(config, cls):
            raise TypeError(f"{self.kind} {name!r} needs a {cls.__name__}, got {type(config).__name__}")
        return factory
