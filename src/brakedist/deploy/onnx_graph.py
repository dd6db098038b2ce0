"""The exported graph: a trained module rewritten for ONNX Runtime's CPU kernels, then ONNX.

Two rewrites, each the same function of the input up to float32 rounding (the export's
parity check, <= 1e-3 ft against the untouched torch module, is the proof):

- **1D stacks as 2D.** ONNX Runtime's blocked-channel (NCHWc) convolutions, its fastest on
  x86, serve 2D convolutions only. A ``Sequential`` whose every layer works on any number
  of spatial axes (Conv1d, BatchNorm1d, MaxPool1d, ReLU, Dropout, the paper's residual
  blocks) is rebuilt with their 2D forms on ``(B, C, 1, L)``: one Unsqueeze before it, one
  Squeeze after, so the runtime keeps the whole stack in its blocked layout and fuses each
  conv with its ReLU and residual Add. A Conv1d outside such a stack becomes a 2D conv
  wrapped in its own Unsqueeze/Squeeze (:class:`_Conv1dAs2d`).
- **BatchNorm folded** into the convolution that feeds it (:func:`fold_batchnorm`): the
  runtime's own Conv+BN fusion does not see through a Squeeze.

Both for speed in ONNX Runtime's CPU kernels (the measurements: docs/deployment.md,
"Inference speed").
"""

from __future__ import annotations

import copy
import logging
import warnings

import torch
import torch.nn.functional as F
from torch import nn
from torch.fx.experimental.optimization import fuse
from torch.fx.proxy import TraceError

from brakedist.models.resnet import ResidualBlock

#: ONNX opset of the export (DFT for specnet's spectra needs >= 17).
OPSET = 18
INPUT_NAME, OUTPUT_NAME = "x", "distance_ft"


class _Conv1dAs2d(nn.Module):
    """A ``Conv1d`` computed as a ``Conv2d`` on ``(B, C, 1, L)``: the same numbers."""

    def __init__(self, conv: nn.Conv1d):
        super().__init__()
        self.weight = nn.Parameter(conv.weight.detach()[:, :, None, :].clone())
        self.bias = None if conv.bias is None else nn.Parameter(conv.bias.detach().clone())
        self.stride, self.padding = (1, conv.stride[0]), (0, conv.padding[0])
        self.dilation, self.groups = (1, conv.dilation[0]), conv.groups

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (B, C, L) -> (B, C, 1, L) -> conv -> (B, C', L')
        y = F.conv2d(
            x.unsqueeze(2),
            self.weight,
            self.bias,
            self.stride,
            self.padding,
            self.dilation,
            self.groups,
        )
        return y.squeeze(2)


def _zero_padded(conv: nn.Conv1d) -> bool:
    return isinstance(conv.padding, tuple) and conv.padding_mode == "zeros"


def _one(v) -> int:
    return int(v if isinstance(v, int) else v[0])


def _as_2d(mod: nn.Module) -> nn.Module | None:
    """The 2D form of ``mod`` on ``(B, C, 1, L)`` (built in place), or None if it has none."""
    if isinstance(mod, nn.Conv1d) and _zero_padded(mod):
        c = nn.Conv2d(
            mod.in_channels,
            mod.out_channels,
            (1, mod.kernel_size[0]),
            (1, mod.stride[0]),
            (0, mod.padding[0]),
            (1, mod.dilation[0]),
            mod.groups,
            mod.bias is not None,
        )
        with torch.no_grad():
            c.weight.copy_(mod.weight[:, :, None, :])
            if mod.bias is not None:
                c.bias.copy_(mod.bias)
        return c
    if type(mod) is nn.BatchNorm1d:
        bn = nn.BatchNorm2d(
            mod.num_features, mod.eps, mod.momentum, mod.affine, mod.track_running_stats
        )
        bn.load_state_dict(mod.state_dict())
        return bn.train(mod.training)
    if type(mod) is nn.MaxPool1d and not mod.return_indices:
        return nn.MaxPool2d(
            (1, _one(mod.kernel_size)),
            (1, _one(mod.stride)),
            (0, _one(mod.padding)),
            (1, _one(mod.dilation)),
            ceil_mode=mod.ceil_mode,
        )
    if isinstance(mod, nn.ReLU | nn.Identity | nn.Dropout):
        return mod  # elementwise: any shape
    # Containers whose forward only chains and adds their children (resnet.py's block).
    if type(mod) is nn.Sequential or type(mod) is ResidualBlock:
        for name, child in mod.named_children():
            new = _as_2d(child)
            if new is None:
                return None
            setattr(mod, name, new)
        return mod
    return None


class _Lifted2d(nn.Module):
    """A 1D ``Sequential`` run as its 2D form on ``(B, C, 1, L)``; ``(B, C, L)`` in and out."""

    def __init__(self, seq: nn.Module):
        super().__init__()
        self.seq = seq

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.seq(x.unsqueeze(2)).squeeze(2)


def convs_as_2d(model: nn.Module) -> nn.Module:
    """A copy of ``model`` with its 1D stacks, and then any other zero-padded ``Conv1d``, as 2D.

    Args:
        model: the registry model.

    Returns:
        The rewritten copy (``model`` itself is not touched).
    """
    model = copy.deepcopy(model)

    def lift(mod: nn.Module) -> None:
        for name, child in mod.named_children():
            if type(child) is nn.Sequential and any(
                isinstance(m, nn.Conv1d) for m in child.modules()
            ):
                new = _as_2d(copy.deepcopy(child))
                if new is not None:
                    setattr(mod, name, _Lifted2d(new))
                    continue
            if isinstance(child, nn.Conv1d) and _zero_padded(child):
                setattr(mod, name, _Conv1dAs2d(child))
            else:
                lift(child)

    lift(model)
    return model


def _n_batchnorms(model: nn.Module) -> int:
    return sum(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in model.modules())


def _fold_in_place(mod: nn.Module) -> nn.Module:
    """``mod`` with each BN fed by a convolution (its only user) folded into it.

    torch.fx traces ``mod`` and finds the pairs from the data flow (so the residual blocks'
    ``bn1(conv1(x))`` count, and a conv whose output also goes elsewhere does not). A module
    fx cannot trace (specnet's spectra: shape-dependent control flow) is folded child by
    child, so its convolution stack still is.
    """
    try:
        fused = fuse(mod, inplace=True)
    except (TraceError, TypeError, RuntimeError, NotImplementedError):
        for name, child in mod.named_children():
            setattr(mod, name, _fold_in_place(child))
        return mod
    # Keep the module itself where there was nothing to fold: a GraphModule only if needed.
    return fused if _n_batchnorms(fused) < _n_batchnorms(mod) else mod


def fold_batchnorm(model: nn.Module) -> tuple[nn.Module, int]:
    """A copy of ``model``, in eval mode, with BatchNorm folded into the preceding convolutions.

    Each BN's scale and shift go into its conv's weight and bias (``fuse_conv_bn_eval``,
    from the running statistics); a BN not fed by a conv alone (specnet's input norm) stays.

    Args:
        model: the registry model (trained); not touched.

    Returns:
        The folded copy and the number of BatchNorms folded away.
    """
    folded = _fold_in_place(copy.deepcopy(model).eval())
    return folded, _n_batchnorms(model) - _n_batchnorms(folded)


class _Graph(nn.Module):
    """The exported graph: per-channel normalisation, then the (rewritten) registry model."""

    def __init__(self, module: nn.Module, conv2d: bool = True, fold_bn: bool = True):
        super().__init__()
        model = convs_as_2d(module.model) if conv2d else module.model
        self.model = fold_batchnorm(model)[0] if fold_bn else copy.deepcopy(model)
        self.register_buffer("mean", module.norm_mean.detach().clone()[None, :, None])
        self.register_buffer("std", module.norm_std.detach().clone()[None, :, None])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (B, 3, L) raw g -> (B,) ft
        return self.model((x - self.mean) / self.std)


def onnx_bytes(
    module: nn.Module,
    length: int,
    *,
    opset: int = OPSET,
    conv2d: bool = True,
    fold_bn: bool = True,
) -> bytes:
    """Export a ``BrakeRegressor`` (raw windows in, ft out) to ONNX, checked in full.

    Args:
        module: the trained module (``norm_mean``, ``norm_std`` and ``model``); not touched.
        length: window length, samples (fixed in the graph).
        opset: ONNX opset.
        conv2d: run 1D convolutions as 2D ones (see the module's docstring).
        fold_bn: fold each BatchNorm into its convolution (:func:`fold_batchnorm`).

    Returns:
        The serialised model: one file, dynamic batch axis, no external data.
    """
    # onnx: the export extra, needed only when exporting.
    import onnx

    graph = _Graph(module, conv2d, fold_bn).eval()
    # Batch 2 in the example: a batch of 1 would let the exporter specialise the axis.
    x = torch.zeros(2, 3, int(length))
    batch = torch.export.Dim("batch", min=1, max=1 << 20)
    logging.getLogger("torch.onnx").setLevel(logging.ERROR)  # "torchvision not installed"
    with warnings.catch_warnings(), torch.inference_mode(False):
        warnings.simplefilter("ignore")
        prog = torch.onnx.export(
            graph,
            (x,),
            dynamo=True,
            opset_version=opset,
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamic_shapes={"x": {0: batch}},
            external_data=False,
            optimize=True,
            verbose=False,
        )
    proto = prog.model_proto
    onnx.checker.check_model(proto, full_check=True)
    return proto.SerializeToString()
