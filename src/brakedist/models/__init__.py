"""Models for braking distance, built by name through the registry.

Every model takes ``(B, 3, L)`` float32 normalised windows and returns ``(B,)`` distances in ft.
The registry knows no model: the model modules (``MODEL_MODULES``) register their factories
when imported, and the registry has them imported (:func:`load_models`) the first time it is
asked for a model. The package itself imports nothing heavy, so the order tracker's modules
(``ordertrack`` and its ``coarse``, ``match``, ``vehicle_check``, ...: NumPy and SciPy only)
load without torch: the torch-free runtime serves an ordertrack ``model.npz``. The registry's
names (``create_model``, ``model_names``, ...) resolve here on first use.
"""

from __future__ import annotations

import importlib

#: The modules whose ``@register`` decorators fill the registry: the networks (torch) and
#: the order tracker (NumPy/SciPy).
MODEL_MODULES = ("linear", "ours", "resnet", "ordertrack")
#: Of those, the ones that import no torch: a lookup of one of their names loads only them,
#: so a tracker's train, evaluate and predict do not pay torch's import (seconds).
LIGHT_MODULES = ("ordertrack",)

_REGISTRY_API = (
    "ModelInfo",
    "count_macs",
    "count_params",
    "create_model",
    "list_models",
    "model_info",
    "model_kind",
    "model_names",
    "model_needs",
    "register",
    "register_tracker",
)


def load_models(light_only: bool = False) -> None:
    """Import the model modules (once; Python caches them), filling the registry.

    Args:
        light_only: only the modules that import no torch (``LIGHT_MODULES``).
    """
    for name in LIGHT_MODULES if light_only else MODEL_MODULES:
        importlib.import_module(f"{__name__}.{name}")


def __getattr__(name: str):
    if name in _REGISTRY_API:  # the registry fills itself on its first lookup
        return getattr(importlib.import_module(f"{__name__}.registry"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["LIGHT_MODULES", "MODEL_MODULES", "load_models", *_REGISTRY_API]
