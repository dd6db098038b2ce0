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


def load_models() -> None:
    """Import every model module (once; Python caches them), filling the registry."""
    for name in MODEL_MODULES:
        importlib.import_module(f"{__name__}.{name}")


def __getattr__(name: str):
    if name in _REGISTRY_API:
        registry = importlib.import_module(f"{__name__}.registry")
        load_models()
        return getattr(registry, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["MODEL_MODULES", "load_models", *_REGISTRY_API]
