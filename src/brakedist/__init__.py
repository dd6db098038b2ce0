"""brakedist: emergency-braking distance from windshield accelerometer windows.

The Python API::

    import brakedist
    ds = brakedist.load_dataset("data/default")
    X, y, _ = brakedist.windows(ds, 6288)
    meta = brakedist.window_metadata(ds, 6288)  # sessions, surfaces, nominal speeds
    est = brakedist.BrakeDistanceRegressor(model="ordertrack").fit(X, y, **meta)

Names are resolved on first access (PEP 562), so ``import brakedist`` stays cheap: torch
and Lightning load only with the estimator.
"""

from __future__ import annotations

import importlib
import importlib.metadata
from typing import TYPE_CHECKING, Any

# pyproject.toml is the one place the version is written; the installed metadata carries it.
try:
    __version__ = importlib.metadata.version("brakedist")
except importlib.metadata.PackageNotFoundError:  # a source tree on PYTHONPATH, not installed
    __version__ = "0+unknown"

#: Public name -> the module that defines it.
_LAZY = {
    "BrakeDistanceRegressor": "brakedist.estimator",
    "load_dataset": "brakedist.data.dataset",
    "windows": "brakedist.api",
    "window_metadata": "brakedist.api",
    "simulate": "brakedist.api",
}

__all__ = [
    "BrakeDistanceRegressor",
    "__version__",
    "load_dataset",
    "simulate",
    "window_metadata",
    "windows",
]

if TYPE_CHECKING:  # for type checkers and IDEs; never run
    from brakedist.api import simulate, window_metadata, windows
    from brakedist.data.dataset import load_dataset
    from brakedist.estimator import BrakeDistanceRegressor


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'brakedist' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
