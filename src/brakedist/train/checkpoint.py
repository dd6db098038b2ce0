"""Atomic checkpoint writes, safe loading of a trained model, batch prediction on raw windows.

Checkpoints are read only through :func:`brakedist.modelfile.read_model_file` (torch's
weights-only unpickler), Lightning's resume included: a model file cannot run code.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from brakedist.errors import InputError, excerpt
from brakedist.io import atomic_write
from brakedist.modelfile import META_KEY, read_model_file
from brakedist.train.module import BrakeRegressor

__all__ = ["META_KEY", "AtomicCheckpointIO", "load_checkpoint", "predict", "read_checkpoint"]


# The file Lightning's ddp_spawn launcher writes rank 0's final weights to (a state dict).
_SPAWN_WEIGHTS = ".temp.ckpt"


def _plain(obj: Any) -> Any:
    """``obj`` with every mapping turned into a plain dict (recursively).

    Lightning keeps hyperparameters in its ``AttributeDict``; the weights-only unpickler
    that reads our files accepts plain containers only, so none other is ever written.
    """
    if isinstance(obj, Mapping):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_plain(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(_plain(v) for v in obj)
    return obj


class AtomicCheckpointIO(TorchCheckpointIO):
    """Write each checkpoint atomically in plain containers; read it back weights-only.

    Writes go to a temp file in the target folder, then ``os.replace``: a crash mid-write
    leaves the previous checkpoint intact (never a truncated file that a later ``resume``
    would trust), and the temp file is removed on failure. Reads (Lightning's
    ``trainer.fit(ckpt_path=...)``) go through :func:`read_checkpoint`, so ``--resume`` is
    as safe as ``predict``.
    """

    def save_checkpoint(
        self, checkpoint: dict[str, Any], path: str | os.PathLike, storage_options: Any = None
    ) -> None:
        """Save ``checkpoint`` to ``path`` atomically.

        Args:
            checkpoint: the state dict Lightning built.
            path: destination file.
            storage_options: unsupported (must be None), as in ``TorchCheckpointIO``.
        """
        if storage_options is not None:
            raise TypeError("AtomicCheckpointIO does not support storage_options")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        checkpoint = {
            k: _plain(v) if k in ("hyper_parameters", META_KEY) else v
            for k, v in checkpoint.items()
        }
        atomic_write(path, lambda f: torch.save(checkpoint, f), fsync=True)

    def load_checkpoint(
        self, path: str | os.PathLike, map_location: Any = None, weights_only: Any = None
    ) -> dict[str, Any]:
        """Read a checkpoint for Lightning's restore, weights-only whatever it asks for.

        Args:
            path: the checkpoint (``trainer.fit(ckpt_path=...)``).
            map_location: ignored: tensors load on CPU and Lightning moves them.
            weights_only: ignored: always True (a resumed file must not run code either).

        Returns:
            The checkpoint dict.

        Raises:
            InputError: see :func:`read_checkpoint`.
        """
        if Path(path).name == _SPAWN_WEIGHTS:
            # ddp_spawn hands rank 0's weights back through a bare state dict it wrote
            # itself; still read weights-only.
            return torch.load(path, map_location="cpu", weights_only=True)
        return read_checkpoint(path)


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Load a checkpoint dict on CPU, weights-only, and check it is a brakedist checkpoint.

    Args:
        path: checkpoint file.

    Returns:
        The raw checkpoint dict.

    Raises:
        InputError: missing, unreadable, holding code or foreign objects (refused before
            anything in it runs), or not written by brakedist.
    """
    return read_model_file(path)


def load_checkpoint(path: str | os.PathLike, ckpt: dict[str, Any] | None = None):
    """Load a trained ``BrakeRegressor`` for inference.

    Args:
        path: a checkpoint written by ``fit`` (best.ckpt or last.ckpt).
        ckpt: the dict :func:`read_checkpoint` already read from ``path`` (saves a second
            read); None reads it.

    Returns:
        ``(module, meta)``: the module in eval mode on CPU (it takes RAW windows in g), and
        the checkpoint's ``brakedist`` metadata (model, model_kwargs, length, train_config,
        contract).

    Raises:
        InputError: the file is not a brakedist checkpoint.
    """
    if ckpt is None:
        ckpt = read_checkpoint(path)
    meta = dict(ckpt[META_KEY])
    hp = dict(ckpt.get("hyper_parameters", {}))
    try:
        module = BrakeRegressor(**hp)
        module.load_state_dict(ckpt["state_dict"])
    except (TypeError, ValueError, RuntimeError, KeyError) as err:
        raise InputError(
            f"checkpoint does not match this brakedist: {excerpt(str(err), 120)}", file=path
        ) from None
    module.eval()
    return module, meta


def predict(module: torch.nn.Module, x_raw: np.ndarray, batch_size: int = 256) -> np.ndarray:
    """Predict distances (ft) for raw windows.

    Args:
        module: a ``BrakeRegressor`` (it normalises internally).
        x_raw: ``(N, 3, L)`` float32 raw acceleration in g; L must be the trained length.
        batch_size: windows per forward pass.

    Returns:
        ``(N,)`` float32 predictions in ft.

    Raises:
        InputError: wrong shape or window length.
    """
    x_raw = np.asarray(x_raw)
    expected = getattr(module, "length", None)
    if x_raw.ndim != 3 or x_raw.shape[1] != 3:
        raise InputError(f"windows must have shape (N, 3, L), got {x_raw.shape}")
    if expected is not None and not getattr(module, "length_agnostic", False):
        if x_raw.shape[2] != expected:
            raise InputError(
                f"this model was trained on windows of {expected} samples, got {x_raw.shape[2]}"
            )
    was_training = module.training
    module.eval()
    device = next(iter(module.buffers())).device
    out = np.empty(len(x_raw), dtype=np.float32)
    with torch.inference_mode():
        for i in range(0, len(x_raw), batch_size):
            xb = torch.from_numpy(np.ascontiguousarray(x_raw[i : i + batch_size], np.float32))
            out[i : i + len(xb)] = module(xb.to(device)).float().cpu().numpy()
    module.train(was_training)
    return out
