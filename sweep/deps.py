"""The sweep extra's packages, imported on first use with one clear error naming the extra when missing."""

from __future__ import annotations

import importlib
from types import ModuleType

from core.errors import NxtwayError

PACKAGES = {"pyarrow": "pyarrow", "dask": "dask[distributed]", "distributed": "dask[distributed]", "matplotlib": "matplotlib"}


def require(module: str) -> ModuleType:
    """Import `module` (pyarrow, distributed, matplotlib), or stop with how to install the sweep extra."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        package = PACKAGES.get(module.split(".")[0], module)
        raise NxtwayError(f"sweeps need {package} ({exc}): install the sweep extra, pip install 'nxtway[sweep]'") from None
