"""Atomic file writes: a temporary sibling, then a rename, so no reader sees half a file."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write a text file via a temporary sibling and a rename.

    Args:
        path: destination (its folder is created).
        text: content.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: str | Path, obj: Any) -> None:
    """Atomic, indented JSON (numpy scalars written as floats).

    Args:
        path: destination.
        obj: JSON-serialisable object.
    """
    write_text_atomic(path, json.dumps(obj, indent=2, default=float) + "\n")
