"""The nxtway application: command line, scenarios and the SIL runner."""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("nxtway")
except _metadata.PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"
