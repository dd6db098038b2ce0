"""Models for braking distance, built by name through the registry.

Every model takes ``(B, 3, L)`` float32 normalised windows and returns ``(B,)`` distances in ft.
"""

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
