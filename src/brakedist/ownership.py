"""A process owns the folder it writes: a lock, and a failed write undone.

A process writing a run (or any output) folder holds ``.brakedist.lock`` (``flock``: freed
if it dies) exclusively; a second one is refused with one line. On a failure the entries
this process created are removed and a ``run.json`` it replaced is put back.

A process that reads a run to write elsewhere (``export``, ``evaluate --data``, ``evaluate
--out``) holds the same lock shared (:func:`reading_folder`): it is refused while a
``train`` or ``calibrate`` writes the run, and such a writer is refused while it reads,
so no checkpoint is taken mid-training. Readers do not exclude one another.
"""

from __future__ import annotations

import fcntl
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path

from filelock import FileLock, Timeout

from brakedist.errors import InputError
from brakedist.io import check_writable, default_mode, ensure_dir
from brakedist.ranks import undone_on_abort
from brakedist.runfolder import RunFolder

#: The lock file a process writing a run folder holds (``flock``: freed if it dies).
LOCK_NAME = ".brakedist.lock"


@contextmanager
def own_folder(out: str | Path, *, keep_on_failure: bool = False) -> Iterator[Path]:
    """Create (or reuse) an output folder, hold its lock, and undo a failed write.

    On an exception the entries this call created are removed (the folder too, if this
    call created it) and a ``run.json`` it replaced is put back, so a failed run leaves
    nothing half written. An interrupt (Ctrl-C, a kill) keeps everything: a killed
    ``train`` resumes from its last checkpoint. A process ended by
    :func:`brakedist.ranks.abort` (another rank of its training failed) is undone too.

    Args:
        out: the folder.
        keep_on_failure: keep what was written even on an exception (``--resume``: the
            checkpoints of earlier epochs are worth more than a tidy folder).

    Yields:
        The folder.

    Raises:
        InputError: the folder cannot be created or written, or another process holds it.
    """
    out = Path(out)
    created = not out.exists()
    ensure_dir(out)
    check_writable(out)
    before = {p.name for p in out.iterdir()}
    meta = RunFolder(out).run_json
    old_meta = meta.read_bytes() if meta.is_file() else None
    lock = FileLock(out / LOCK_NAME)
    try:
        lock.acquire(timeout=0)
    except Timeout:
        raise InputError(
            "another brakedist process is using this folder; wait for it or use another --out",
            out,
        ) from None
    except OSError as err:
        raise InputError(f"cannot lock the folder ({err.strerror})", out) from None
    undo = lambda: _undo(out, created, before, old_meta)  # noqa: E731
    try:
        with nullcontext() if keep_on_failure else undone_on_abort(undo):
            yield out
    except Exception:
        if not keep_on_failure:
            undo()
        raise
    finally:
        lock.release()


@contextmanager
def reading_folder(folder: str | Path) -> Iterator[Path]:
    """Hold a run folder's lock shared while reading it (its checkpoint, run.json).

    A folder whose lock file can neither be opened nor created (read-only, someone
    else's) has no brakedist writer that could lock it either, and is read unlocked.

    Args:
        folder: the run folder.

    Yields:
        The folder.

    Raises:
        InputError: a process writes the folder now (it holds the lock exclusively).
    """
    folder = Path(folder)
    fd = None
    for flags in (os.O_RDWR | os.O_CREAT, os.O_RDONLY):
        try:
            fd = os.open(folder / LOCK_NAME, flags, default_mode())
            break
        except OSError:
            continue
    try:
        if fd is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except OSError:
                raise InputError(
                    "another brakedist process is writing this run (train or calibrate); "
                    "wait for it to finish",
                    folder,
                ) from None
        yield folder
    finally:
        if fd is not None:
            os.close(fd)  # closing frees the lock


def _undo(out: Path, created: bool, before: set[str], old_meta: bytes | None) -> None:
    """Remove what a failed write added to ``out`` (all of it, if it created ``out``)."""
    if created:
        shutil.rmtree(out, ignore_errors=True)
        return
    for p in out.iterdir():
        if p.name not in before and p.name != LOCK_NAME:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
    if old_meta is not None:
        RunFolder(out).run_json.write_bytes(old_meta)
