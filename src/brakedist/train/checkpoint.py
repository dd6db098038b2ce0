"""Atomic checkpoint writes, loading a trained model, and batch prediction on raw windows."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from brakedist.errors import InputError

META_KEY = "brakedist"


def chmod_default(path: str | os.PathLike) -> None:
    """Give a ``mkstemp`` file (mode 0600) the mode a plain ``open`` would give it.

    Args:
        path: the file.
    """
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


class AtomicCheckpointIO(TorchCheckpointIO):
    """Write each checkpoint to a temp file in the target folder, then ``os.replace`` it.

    A crash mid-write leaves the previous checkpoint intact (never a truncated file that a
    later ``resume`` would trust), and the temp file is removed on failure.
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
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                torch.save(checkpoint, f)
                f.flush()
                os.fsync(f.fileno())
            chmod_default(tmp)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Load a checkpoint dict on CPU and check it is a brakedist checkpoint.

    Args:
        path: checkpoint file.

    Returns:
        The raw checkpoint dict.

    Raises:
        InputError: missing, unreadable, or not written by brakedist.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("checkpoint not found", file=path)
    try:
        # Our own files: Lightning checkpoints hold plain containers but also its
        # AttributeDict hparams, so the restricted weights-only loader cannot be used.
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # noqa: BLE001 - any unpickling failure means "not ours"
        raise InputError(f"not a readable checkpoint ({type(err).__name__})", file=path) from None
    if not isinstance(ckpt, dict) or META_KEY not in ckpt or "state_dict" not in ckpt:
        raise InputError("not a brakedist checkpoint (no 'brakedist' metadata)", file=path)
    return ckpt


def load_checkpoint(path: str | os.PathLike):
    """Load a trained ``BrakeRegressor`` for inference.

    Args:
        path: a checkpoint written by ``fit`` (best.ckpt or last.ckpt).

    Returns:
        ``(module, meta)``: the module in eval mode on CPU (it takes RAW windows in g), and
        the checkpoint's ``brakedist`` metadata (model, model_kwargs, length, train_config,
        contract).

    Raises:
        InputError: the file is not a brakedist checkpoint.
    """
    from brakedist.train.module import BrakeRegressor

    ckpt = read_checkpoint(path)
    meta = dict(ckpt[META_KEY])
    hp = dict(ckpt.get("hyper_parameters", {}))
    try:
        module = BrakeRegressor(**hp)
        module.load_state_dict(ckpt["state_dict"])
    except (TypeError, RuntimeError, KeyError) as err:
        raise InputError(f"checkpoint does not match this brakedist: {err}", file=path) from None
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
