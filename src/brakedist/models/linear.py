"""The paper's baseline: flatten the window and apply one fully connected layer."""

from __future__ import annotations

import torch
from torch import nn

from brakedist.data.layout import PAPER_LENGTH
from brakedist.models.registry import register


class LinearBaseline(nn.Module):
    """Flatten ``(B, 3, L)`` to ``(B, 3L)`` and apply ``nn.Linear(3L, 1)``.

    The weight starts at zero, so the model starts as the constant ``init_bias`` (the
    training-label mean when ``fit`` builds it) and a large input cannot blow up the first
    SGD steps.

    Args:
        length: window length in samples.
        init_bias: initial output bias in ft.
    """

    def __init__(self, length: int, init_bias: float = 0.0):
        super().__init__()
        self.length = int(length)
        self.fc = nn.Linear(3 * self.length, 1)
        nn.init.zeros_(self.fc.weight)
        nn.init.constant_(self.fc.bias, float(init_bias))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (B, 3, L) -> (B, 3L) -> (B, 1) -> (B,)
        return self.fc(x.flatten(1)).squeeze(1)


@register(
    "linear",
    input_form="1d",
    default_length=PAPER_LENGTH,
    description="paper baseline: flatten -> one Linear(3L, 1)",
)
def _linear(length: int, sample_rate: float, init_bias: float = 0.0) -> nn.Module:
    # sample_rate unused: the baseline weighs samples, not frequencies.
    return LinearBaseline(length, init_bias=init_bias)
