"""Models for braking distance, built by name through the registry.

Every model takes ``(B, 3, L)`` float32 normalised windows and returns ``(B,)`` distances in ft.
The registry knows no model; importing this package imports every model module (as timm's
``models/__init__`` does), whose ``@register`` decorators fill it.
"""

# The model modules, imported for their registrations (each registers its factories).
from brakedist.models import linear, ours, resnet  # noqa: F401
from brakedist.models.registry import (
    ModelInfo,
    count_macs,
    count_params,
    create_model,
    list_models,
    model_info,
    model_names,
    register,
)

__all__ = [
    "ModelInfo",
    "count_macs",
    "count_params",
    "create_model",
    "list_models",
    "model_info",
    "model_names",
    "register",
]
