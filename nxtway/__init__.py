"""The nxtway application: command line, scenarios and the SIL runner."""


def __getattr__(name: str) -> str:
    """`__version__`, looked up on first use: importlib.metadata costs 0.1 s that `nxtway` would otherwise spend before it can take a Ctrl-C."""
    if name != "__version__":
        raise AttributeError(f"module 'nxtway' has no attribute {name!r}")
    from importlib import metadata

    try:
        version = metadata.version("nxtway")
    except metadata.PackageNotFoundError:  # running from a source tree that was never installed
        version = "0+unknown"
    globals()["__version__"] = version
    return version
