"""Reading a model file without running anything in it.

A ``.ckpt`` is a pickle, and unpickling can call any function the file names. Every
checkpoint brakedist reads (``predict``, ``evaluate``, ``train --resume`` and Lightning's own
restore) goes through :func:`read_model_file`, which uses torch's weights-only unpickler:
it builds tensors, numbers, strings and plain containers, and refuses any other global
before calling it. Our own checkpoints hold nothing else (the config and the input
contract are plain dicts), so nothing is lost.

This module needs torch only (not Lightning), so ``predict`` can check a file and its
input before paying for Lightning's import.
"""

from __future__ import annotations

import math
import os
import pickle
import re
from pathlib import Path
from typing import Any

import torch

from brakedist.errors import InputError

META_KEY = "brakedist"

_GLOBAL = re.compile(r"GLOBAL ([A-Za-z_][\w.]{0,79})")


def read_model_file(path: str | os.PathLike) -> dict[str, Any]:
    """Load a checkpoint dict on CPU with the weights-only unpickler and check its metadata.

    Args:
        path: checkpoint file.

    Returns:
        The raw checkpoint dict (``state_dict``, Lightning's training state, and the
        ``brakedist`` metadata: model, model_kwargs, length, train_config, contract).

    Raises:
        InputError: missing or unreadable; holds anything but weights and plain data (a
            pickle that would run code is refused before it runs); not written by brakedist;
            metadata of the wrong types.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("checkpoint not found", file=path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        # torch's refusal names the global the file asked for; that name is all we echo.
        m = _GLOBAL.search(str(err))
        what = f" ({m.group(1)})" if m else ""
        raise InputError(
            f"refused: the file holds code or objects other than weights{what}; "
            "only checkpoints written by brakedist load",
            file=path,
        ) from None
    except Exception as err:  # noqa: BLE001 - any other failure means "not a checkpoint"
        raise InputError(f"not a readable checkpoint ({type(err).__name__})", file=path) from None
    if not isinstance(ckpt, dict) or META_KEY not in ckpt or "state_dict" not in ckpt:
        raise InputError("not a brakedist checkpoint (no 'brakedist' metadata)", file=path)
    _check_meta(ckpt, path)
    return ckpt


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _check_meta(ckpt: dict[str, Any], path: Path) -> None:
    """The fields callers read, with the types they assume (else one line, not a TypeError)."""
    meta = ckpt[META_KEY]
    problems = []
    if not isinstance(meta, dict):
        problems.append("metadata is not a table")
    else:
        if not isinstance(meta.get("model"), str):
            problems.append("model")
        if not (isinstance(meta.get("length"), int) and meta["length"] > 0):
            problems.append("length")
        c = meta.get("contract")
        if not isinstance(c, dict):
            problems.append("contract")
        else:
            if not (_number(c.get("sample_rate")) and c["sample_rate"] > 0):
                problems.append("contract.sample_rate")
            if not (isinstance(c.get("window_length"), int) and c["window_length"] > 0):
                problems.append("contract.window_length")
    if not isinstance(ckpt["state_dict"], dict):
        problems.append("state_dict")
    hp = ckpt.get("hyper_parameters", {})
    if not isinstance(hp, dict):
        problems.append("hyper_parameters")
    if problems:
        raise InputError(
            "damaged brakedist checkpoint: bad or missing " + ", ".join(problems), file=path
        )
