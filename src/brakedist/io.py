"""Atomic file writes (a temporary sibling, then a rename) and output folders checked once."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

from brakedist.errors import InputError


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write a text file via a temporary sibling and a rename.

    Args:
        path: destination (its folder is created).
        text: content.

    Raises:
        InputError: the folder cannot be created or written (one line, not an OSError).
    """
    path = Path(path)
    ensure_dir(path.parent)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    except OSError as err:
        raise InputError(f"cannot write here ({err.strerror})", path.parent) from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except OSError as err:
        Path(tmp).unlink(missing_ok=True)
        raise InputError(f"cannot write ({err.strerror})", path) from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _finite(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (JSON has no NaN or Infinity)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy scalars and arrays
        return _finite(obj.tolist())
    return obj


def json_text(obj: Any, indent: int | None = 2) -> str:
    """Strict JSON text: numpy scalars as numbers, NaN and infinities as null.

    Python's ``json`` writes ``NaN`` and ``Infinity`` by default, which no other JSON
    reader accepts; the figures we write are never meant to be read that way.

    Args:
        obj: JSON-serialisable object (numpy scalars allowed).
        indent: as for ``json.dumps``.

    Returns:
        The text, without a final newline.
    """
    return json.dumps(_finite(obj), indent=indent, allow_nan=False)


def write_json(path: str | Path, obj: Any) -> None:
    """Atomic, indented JSON (numpy scalars written as floats).

    A NaN figure (e.g. the MAE of an empty group) is written as ``NaN``, which Python's
    reader, the only one of our files' readers, takes back as a float.

    Args:
        path: destination.
        obj: JSON-serialisable object.
    """
    write_text_atomic(path, json.dumps(obj, indent=2, default=float) + "\n")


def ensure_dir(path: str | Path) -> Path:
    """Create an output folder (and its parents) or say in one line why it cannot be.

    Args:
        path: the folder.

    Returns:
        The folder, as a ``Path``.

    Raises:
        InputError: it exists as a file, or cannot be created (permissions, read-only
            file system, a parent that is a file).
    """
    path = Path(path)
    if path.is_dir():
        return path
    if path.exists():
        raise InputError("exists and is not a folder", path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise InputError("a parent of this path is a file, not a folder", path) from None
    except OSError as err:
        raise InputError(f"cannot create the folder ({err.strerror})", path) from None
    return path


def check_writable(path: str | Path) -> None:
    """Prove a folder is writable by creating and removing a file in it.

    ``os.access`` answers for the real user id and ignores read-only mounts and ACLs;
    only a real write gives the truth, and this one happens before any work.

    Args:
        path: an existing folder.

    Raises:
        InputError: the folder is not writable.
    """
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=path)
    except OSError as err:
        raise InputError(f"cannot write into this folder ({err.strerror})", path) from None
    os.close(fd)
    os.unlink(probe)
