"""nxtway's installed version, looked up on first use: importlib.metadata costs about 0.1 s that a command would otherwise
spend before it can take a Ctrl-C."""

from __future__ import annotations

import functools


@functools.cache
def software_version() -> str:
    """The installed distribution's version, or "0+unknown" when running from a source tree that was never installed."""
    from importlib import metadata

    try:
        return metadata.version("nxtway")
    except metadata.PackageNotFoundError:
        return "0+unknown"
