"""The paper's residual CNN (Table 1), one definition for 1D and 2D inputs.

Layout (``dim`` picks Conv1d/Conv2d, k x k kernels in 2D)::

    Conv 1x1 3->16
    residual block 1 (16 ch): conv k15 p7 + BN + ReLU, conv k7 p3 + BN, + input, ReLU
    max-pool k3 s2
    Conv 1x1 16->32
    residual block 2 (32 ch): conv k7 p3 + BN + ReLU, conv k3 p1 + BN, + input, ReLU
    max-pool k3 s2
    flatten, Linear -> 1

At length 6288 (1D): 67,041 parameters and 69.6 M multiply-adds, the paper's figures.
The 2D model takes 10,000 samples reshaped row by row to 3 x 100 x 100.
"""

from __future__ import annotations

import torch
from torch import nn

from brakedist.data.layout import PAPER_LENGTH, PAPER_LENGTH_2D
from brakedist.models.registry import register

_CONV = {1: nn.Conv1d, 2: nn.Conv2d}
_BN = {1: nn.BatchNorm1d, 2: nn.BatchNorm2d}
_POOL = {1: nn.MaxPool1d, 2: nn.MaxPool2d}


class ResidualBlock(nn.Module):
    """Two same-padded convolutions with BN, an identity shortcut and a final ReLU.

    Args:
        channels: input = output channels.
        k1: kernel of the first conv (odd; padding k1 // 2 keeps the length).
        k2: kernel of the second conv (odd).
        dim: 1 for Conv1d, 2 for Conv2d (k x k kernels).
    """

    def __init__(self, channels: int, k1: int, k2: int, dim: int = 1):
        super().__init__()
        conv, bn = _CONV[dim], _BN[dim]
        self.conv1 = conv(channels, channels, k1, padding=k1 // 2)
        self.bn1 = bn(channels)
        self.conv2 = conv(channels, channels, k2, padding=k2 // 2)
        self.bn2 = bn(channels)
        self.relu = nn.ReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (B, C, L) or (B, C, H, W); shape is preserved.
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return self.relu(y + x)


def pooled_size(n: int) -> int:
    """Output size of ``MaxPool(kernel 3, stride 2)`` on ``n`` positions.

    Args:
        n: input size along one axis.

    Returns:
        ``floor((n - 3) / 2) + 1``.
    """
    return (n - 3) // 2 + 1


class PaperResNet(nn.Module):
    """The paper's CNN: Table 1 with a flatten + Linear head.

    Args:
        length: window length in samples (for 2D, must be ``side * side``).
        dim: 1 (sequence) or 2 (row-by-row square image).
        init_bias: initial output bias in ft (the training-label mean, so training starts
            near the mean predictor).
    """

    def __init__(self, length: int, dim: int = 1, init_bias: float = 0.0):
        super().__init__()
        self.length, self.dim = int(length), int(dim)
        if dim == 2:
            side = round(length**0.5)
            if side * side != length:
                raise ValueError(f"2D model needs a square length, got {length}")
            self.side = side
            spatial = pooled_size(pooled_size(side)) ** 2  # 100 -> 49 -> 24: 576
        else:
            self.side = 0
            spatial = pooled_size(pooled_size(length))  # 6288 -> 3143 -> 1571
        if spatial < 1:
            raise ValueError(f"window of {length} samples is too short for this model")
        conv, pool = _CONV[dim], _POOL[dim]
        self.features = nn.Sequential(
            conv(3, 16, 1),
            ResidualBlock(16, 15, 7, dim),
            pool(3, 2),
            conv(16, 32, 1),
            ResidualBlock(32, 7, 3, dim),
            pool(3, 2),
        )
        self.fc = nn.Linear(32 * spatial, 1)
        nn.init.constant_(self.fc.bias, float(init_bias))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        if self.dim == 2:
            # (B, 3, L) -> (B, 3, side, side), row by row (C order), as in the paper.
            x = x.reshape(b, 3, self.side, self.side)
        # features: (B, 32, 1571) in 1D at 6288; (B, 32, 24, 24) in 2D.
        return self.fc(self.features(x).flatten(1)).squeeze(1)


@register(
    "resnet1d",
    input_form="1d",
    default_length=PAPER_LENGTH,
    description="paper 1D residual CNN (Table 1), flatten head",
)
def _resnet1d(length: int, sample_rate: float, init_bias: float = 0.0) -> nn.Module:
    # sample_rate unused: the paper's CNN sees samples, not frequencies.
    return PaperResNet(length, dim=1, init_bias=init_bias)


@register(
    "resnet2d",
    input_form="2d",
    default_length=PAPER_LENGTH_2D,
    description="paper 2D residual CNN (Table 1, k x k kernels) on 3 x 100 x 100",
)
def _resnet2d(length: int, sample_rate: float, init_bias: float = 0.0) -> nn.Module:
    # sample_rate unused, as for resnet1d.
    return PaperResNet(length, dim=2, init_bias=init_bias)
