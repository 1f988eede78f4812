"""The nxtway application: the command line and its commands."""


def __getattr__(name: str) -> str:
    """`__version__`, looked up on first use (core.version)."""
    if name != "__version__":
        raise AttributeError(f"module 'nxtway' has no attribute {name!r}")
    from core.version import software_version

    return software_version()
