"""Atomic file writes (a temporary sibling, then a rename), output folders checked once, and
the lines of a file that grows (``stream --follow``)."""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

from brakedist.errors import InputError


def _umask() -> int:
    """The process umask, read without changing it where the kernel allows."""
    try:
        # Linux: read-only, so no thread that creates a file meanwhile sees a wrong umask.
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def default_mode(folder: bool = False) -> int:
    """The one permission rule: the mode a plain ``open`` (or ``mkdir``) would give.

    ``mkstemp`` and ``mkdtemp`` create 0600 and 0700 entries; every file and folder we
    write atomically is given ``0o666`` (folders ``0o777``) less the umask instead, so our
    outputs look like any other program's.

    Args:
        folder: the mode of a folder rather than of a file.

    Returns:
        The mode bits.
    """
    return (0o777 if folder else 0o666) & ~_umask()


Writer = Callable[[BinaryIO], object]


def atomic_write(path: str | Path, data: bytes | str | Writer, *, fsync: bool = False) -> Path:
    """Write a file via a temporary sibling and a rename: the one atomic writer.

    A crash mid-write leaves the previous file (or none), never a truncated one; the
    temporary file is removed on any failure. The file gets :func:`default_mode`.

    Args:
        path: destination; its folder must exist.
        data: the bytes, the text (UTF-8), or ``write(fileobj)`` that writes into a binary
            file object (``np.save``, ``torch.save``, pyarrow's CSV writer).
        fsync: flush the file to the disk before the rename (checkpoints).

    Returns:
        ``path``, as a ``Path``.

    Raises:
        OSError: as raised by the file system (callers that face users turn it into an
            :class:`~brakedist.errors.InputError`, as :func:`write_text_atomic` does).
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            if isinstance(data, str):
                fh.write(data.encode("utf-8"))
            elif isinstance(data, bytes | bytearray | memoryview):
                fh.write(data)
            else:
                data(fh)
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        os.chmod(tmp, default_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path: str | Path, text: str | bytes) -> None:
    """Write a file atomically (:func:`atomic_write`), creating its folder; errors in one line.

    Args:
        path: destination (its folder is created).
        text: content, text (UTF-8) or bytes.

    Raises:
        InputError: the folder cannot be created or written (one line, not an OSError).
    """
    path = Path(path)
    ensure_dir(path.parent)
    try:
        atomic_write(path, text)
    except OSError as err:
        raise InputError(f"cannot write ({err.strerror or type(err).__name__})", path) from None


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


def check_out_path(path: str | Path) -> None:
    """Say in one line, before any work, why :func:`ensure_dir` would fail; create nothing.

    A command that loads a heavy stack (torch, Lightning: seconds) before it makes its
    output folder calls this first, so that a wrong ``--out`` is refused at once and
    nothing is left behind (the folder itself is made later, by the code that undoes it
    on a failure).

    Args:
        path: the output folder to be.

    Raises:
        InputError: it exists as a file, a parent is a file, or the folder (or the nearest
            existing parent, where it is yet to be made) cannot be written.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError("exists and is not a folder", path)
    near = path
    while not near.exists() and near != near.parent:
        near = near.parent
    if not near.is_dir():
        raise InputError("a parent of this path is a file, not a folder", path)
    why = _write_probe(near)
    if why is not None:
        what = "write into this folder" if near == path else "create the folder"
        raise InputError(f"cannot {what} ({why})", path)


def check_writable(path: str | Path) -> None:
    """Prove a folder is writable by creating and removing a file in it.

    ``os.access`` answers for the real user id and ignores read-only mounts and ACLs;
    only a real write gives the truth, and this one happens before any work.

    Args:
        path: an existing folder.

    Raises:
        InputError: the folder is not writable.
    """
    why = _write_probe(Path(path))
    if why is not None:
        raise InputError(f"cannot write into this folder ({why})", path)


def _write_probe(folder: Path) -> str | None:
    """Create and remove a file in ``folder``; None where that worked, else why not."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=folder)
    except OSError as err:
        return err.strerror or type(err).__name__
    os.close(fd)
    os.unlink(probe)
    return None


#: The longest line a stream reads, bytes (a session row is under 100); the rest of a
#: longer one is read and dropped a piece at a time, never held.
MAX_STREAM_LINE_BYTES = 64 << 10
#: What :func:`read_lines` and :func:`follow_lines` give in place of an over-long line: no
#: reader takes it for a row (the NUL byte), so it counts as one unreadable row.
OVERLONG = b"\x00over-long line\n"


def read_lines(fh: BinaryIO, limit: int = MAX_STREAM_LINE_BYTES) -> Iterator[bytes]:
    """The lines of a binary stream, each at most ``limit`` bytes (plus its newline).

    A longer line comes out as :data:`OVERLONG` at once (a reader may stop there: a header
    of ``/dev/zero`` is refused at once), and its rest is read in pieces of ``limit`` bytes
    and dropped when the next line is asked for: memory stays bounded whatever the input.

    Args:
        fh: a binary file object with ``readline(size)`` (``sys.stdin.buffer``).
        limit: the longest line kept, bytes.
    """
    while True:
        ln = fh.readline(limit + 1)
        if not ln:
            return
        if len(ln) <= limit or ln.endswith(b"\n"):
            yield ln
            continue
        yield OVERLONG
        while True:  # drop the rest of the line
            rest = fh.readline(limit)
            if not rest or rest.endswith(b"\n"):
                break


def check_timeout(seconds: float | None, what: str = "--idle-timeout") -> float | None:
    """A wait in seconds that ends: finite and >= 0 (None: no limit).

    Raises:
        InputError: NaN (a comparison with it is never true, so the wait would never end),
            an infinity or a negative number.
    """
    if seconds is None:
        return None
    if not (math.isfinite(seconds) and seconds >= 0):
        raise InputError(
            f"{what} must be a finite number of seconds >= 0, got {seconds:g} "
            "(leave it out to wait without end)"
        )
    return float(seconds)


def _replaced(fh: BinaryIO, path) -> bool:
    """Whether ``path`` now names another file than the one ``fh`` reads (a rename over it,
    or a delete and create); False while nothing is at ``path``."""
    try:
        now = os.stat(path)
    except OSError:
        return False
    mine = os.fstat(fh.fileno())
    return (now.st_dev, now.st_ino) != (mine.st_dev, mine.st_ino)


def follow_lines(
    path,
    *,
    poll_s: float = 0.05,
    idle_timeout_s: float | None = None,
    limit: int = MAX_STREAM_LINE_BYTES,
) -> Iterator[bytes]:
    """Lines of a file that grows (``tail -F``), complete lines only.

    A file truncated under the reader (a logger's ``copytruncate``) is read again from its
    start; a file replaced at ``path`` (renamed over, or deleted and created again) is
    opened anew once the old one is read to its end. Lines are capped as in
    :func:`read_lines`.

    Args:
        path: the file.
        poll_s: wait between looks when no new line has come.
        idle_timeout_s: stop after this long without a new line (None: never).
        limit: the longest line kept, bytes.

    Raises:
        InputError: the file cannot be opened; a timeout that is not finite and >= 0.
    """
    idle_timeout_s = check_timeout(idle_timeout_s)
    try:
        fh = open(path, "rb")  # noqa: SIM115 - held for the generator's life
    except OSError as err:
        raise InputError(f"cannot read ({err.strerror})", file=path) from None
    try:
        part = b""
        dropping = False  # inside an over-long line: its bytes are read and dropped
        last = time.monotonic()
        while True:
            ln = fh.readline(limit + 1 - len(part))
            if ln:
                last = time.monotonic()
                line, part, dropping = _assemble(part, dropping, ln, limit)
                if line is not None:
                    yield line
                continue
            # At the end of what is there: truncated, replaced, idle, or just waiting.
            if os.fstat(fh.fileno()).st_size < fh.tell():
                fh.seek(0)
                part, dropping = b"", False
                continue
            new = _reopen(path) if _replaced(fh, path) else None
            if new is not None:
                if part:  # the old file's last line, without its newline
                    yield part
                fh.close()
                fh, part, dropping = new, b"", False
                last = time.monotonic()
                continue
            if idle_timeout_s is not None and time.monotonic() - last >= idle_timeout_s:
                if part:
                    yield part
                return
            time.sleep(poll_s)
    finally:
        fh.close()


def _assemble(part: bytes, dropping: bool, ln: bytes, limit: int):
    """Add a piece read to the line being assembled: ``(line to give or None, part,
    dropping)``. A line past ``limit`` is given as :data:`OVERLONG` and its rest dropped."""
    if dropping:  # the rest of an over-long line, already given as OVERLONG
        return None, part, not ln.endswith(b"\n")
    part += ln
    if part.endswith(b"\n"):
        return part, b"", False
    if len(part) > limit:
        return OVERLONG, b"", True
    return None, part, False


def _reopen(path) -> BinaryIO | None:
    """The file now at ``path``, or None where it is gone again meanwhile (look next time)."""
    try:
        return open(path, "rb")  # noqa: SIM115 - held for the generator's life
    except OSError:
        return None
