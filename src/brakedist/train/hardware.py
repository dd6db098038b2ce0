"""Where and how fit() computes: accelerator, devices, strategy, precision, determinism."""

from __future__ import annotations

import types
from typing import Any

import torch
import torch.nn.functional as F

from brakedist.train.config import TrainConfig

#: CPU kinds, by their fastest bf16 path: :func:`cpu_kind` names the one at hand.
CPU_KINDS = ("amx", "avx512_bf16", "avx2", "other")

# Per CPU kind, the networks whose training step is >= 1.3x faster in bf16 autocast than in
# fp32 and whose bf16 accuracy was measured too; every other network trains in fp32. The
# measurements behind each set are in docs/training.md ("Precision").
BF16_NETS: dict[str, frozenset[str]] = {
    "amx": frozenset({"resnet2d", "resnet1d"}),
    "avx512_bf16": frozenset({"resnet2d"}),
    "avx2": frozenset(),
    "other": frozenset(),
}


def resolve_precision(precision: str, model_name: str, device: str) -> str:
    """The precision to train with: ``"32"`` or ``"bf16"``.

    Args:
        precision: ``"32"``, ``"bf16"`` or ``"auto"``: on a GPU with bf16, bf16; on a CPU,
            bf16 where :data:`BF16_NETS` lists the model for this CPU's :func:`cpu_kind`.
        model_name: registry name.
        device: ``"cpu"`` or ``"cuda"``.

    Returns:
        ``"32"`` or ``"bf16"``.
    """
    if precision != "auto":
        return precision
    if device == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "32"
    return "bf16" if model_name in BF16_NETS[cpu_kind()] else "32"


def _cpu_flags() -> set[str] | None:
    """The first ``flags`` line of /proc/cpuinfo (None where there is none)."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                if key.strip() == "flags":
                    return set(value.split())
    except OSError:
        pass
    return None


def cpu_kind() -> str:
    """This CPU's kind, one of :data:`CPU_KINDS`, by its fastest bf16 path.

    ``amx``: AMX-BF16 tiles (Sapphire Rapids and later Xeons). ``avx512_bf16``: AVX512-BF16
    dot products without AMX (AMD Zen 4 and Zen 5, Intel Cooper Lake). ``avx2``: an x86 CPU
    without bf16 instructions (AVX2, or AVX-512 without BF16), where bf16 is emulated.
    ``other``: none of these flags seen (another architecture, or no /proc/cpuinfo and a
    torch that does not say).
    """
    flags = _cpu_flags()
    if flags is not None:
        if "amx_bf16" in flags:
            return "amx"
        if "avx512_bf16" in flags:
            return "avx512_bf16"
        if "avx2" in flags:
            return "avx2"
        return "other"
    cap = torch.backends.cpu.get_cpu_capability()  # not every torch build reports bf16
    return {"AMX": "amx", "AVX512_BF16": "avx512_bf16", "AVX512": "avx2", "AVX2": "avx2"}.get(
        cap, "other"
    )


def cpu_has_bf16() -> bool:
    """Whether this CPU has native bf16 units (AMX or AVX512-BF16)."""
    return cpu_kind() in ("amx", "avx512_bf16")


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
