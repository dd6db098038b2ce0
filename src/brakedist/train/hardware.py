"""Where and how fit() computes: accelerator, devices, strategy, precision, determinism."""

from __future__ import annotations

import types
from typing import Any

import torch
import torch.nn.functional as F

from brakedist.train.config import TrainConfig

# bf16 autocast pays on a CPU with AMX / AVX512-BF16 for the convolution-heavy nets, where
# its accuracy was measured too (benchmarks/bench_train.py on quiet cores of this project's
# 2-core Xeon: resnet2d 7.2x, resnet1d 1.7x; the small nets gain ~1.1x; docs/training.md).
# Measured on shared cores, bf16 looks no faster: compare quiet timings only.
_BF16_ON_CPU = frozenset({"resnet2d", "resnet1d"})


def resolve_precision(precision: str, model_name: str, device: str) -> str:
    """The precision to train with: ``"32"`` or ``"bf16"``.

    Args:
        precision: ``"32"``, ``"bf16"`` or ``"auto"`` (per model and device, as measured).
        model_name: registry name.
        device: ``"cpu"`` or ``"cuda"``.

    Returns:
        ``"32"`` or ``"bf16"``.
    """
    if precision != "auto":
        return precision
    if device == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "32"
    return "bf16" if model_name in _BF16_ON_CPU and cpu_has_bf16() else "32"


def cpu_has_bf16() -> bool:
    """Whether this CPU has native bf16 matrix units (AMX or AVX512-BF16)."""
    cap = torch.backends.cpu.get_cpu_capability()
    if cap in ("AVX512_BF16", "AMX"):  # not every torch build reports these
        return True
    try:
        with open("/proc/cpuinfo") as f:
            flags = f.read(65536)
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def trainer_kwargs(cfg: TrainConfig, model_name: str) -> dict[str, Any]:
    """The Trainer's accelerator, devices, strategy, precision and determinism for ``cfg``.

    ``accelerator="auto"``: a GPU where one is visible (CUDA path unverified on a GPU in
    this project: see docs/training.md), else the CPU. Deterministic kernels: required on CPU;
    on CUDA ``warn`` (``torch.use_deterministic_algorithms(True, warn_only=True)``), as
    some CUDA kernels have no deterministic version. Several devices: our own samplers
    shard the data (``use_distributed_sampler=False``), and on GPUs BatchNorm statistics are
    synchronised (``SyncBatchNorm``, CUDA only), so N devices train as one.

    Args:
        cfg: the training configuration.
        model_name: registry name (the automatic precision depends on it).

    Returns:
        Keyword arguments for ``lightning.pytorch.Trainer``.
    """
    cuda = torch.cuda.is_available()
    prec = resolve_precision(cfg.precision, model_name, "cuda" if cuda else "cpu")
    kw: dict[str, Any] = {
        "accelerator": "auto",
        "devices": cfg.devices,
        "num_nodes": cfg.nodes,
        "precision": "bf16-mixed" if prec == "bf16" else "32-true",
        "deterministic": "warn" if cuda else True,
        "use_distributed_sampler": False,
    }
    world = cfg.devices * cfg.nodes
    if world > 1 or cfg.strategy != "auto":
        kw["strategy"] = cfg.strategy
        kw["sync_batchnorm"] = cuda and world > 1
    return kw


def _fp32_linear(self: torch.nn.Linear, x: torch.Tensor) -> torch.Tensor:
    with torch.autocast(x.device.type, enabled=False):
        return F.linear(x.float(), self.weight, self.bias)


def fp32_head(model: torch.nn.Module) -> None:
    """Run the model's output layer (``fc`` or ``head``) in fp32 under bf16 autocast.

    The head's bias holds the label mean (~30 ft), where bf16 steps by 0.125 ft: in bf16
    every prediction, hence the loss and the validation MAE, would be rounded to that grid.
    Patched on this instance only, for training (the saved weights and a loaded model are
    unchanged; inference runs in fp32).
    """
    head = getattr(model, "fc", None)
    if not isinstance(head, torch.nn.Linear):
        head = getattr(model, "head", None)
    if isinstance(head, torch.nn.Linear):
        head.forward = types.MethodType(_fp32_linear, head)
