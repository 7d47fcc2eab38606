"""vlacell's shared package: wire messages, the topic table, the Zenoh bus, the service runtime, settings."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("vlacell")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+source"
