"""Writing the contract's layout: session CSVs and whole data sets, all or nothing.

A session CSV is written through :func:`brakedist.io.atomic_write`; a data set is built
in a locked hidden sibling folder and renamed into place, so a crash leaves either the
old data set or the new one, never a mix, and the next writer removes what a killed one
left behind. The destination itself is claimed (:func:`claim_output`) for the whole write:
a second writer into the same folder is refused at once, rather than both reporting
success while one's data set replaces the other's.
"""

from __future__ import annotations

import glob
import math
import os
import shutil
import tempfile
import time
import zipfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

try:
    import fcntl
except ImportError:  # Windows: temp folders are then cleaned by age only
    fcntl = None  # type: ignore[assignment]

from brakedist.data.index_files import entry_csv_text, truth_csv_text
from brakedist.data.layout import (
    CHANNELS,
    SESSIONS_DIR,
    SessionEntry,
    TruthRow,
    max_session_bytes,
    too_big,
)
from brakedist.errors import InputError
from brakedist.io import atomic_write, default_mode


def _session_table(signal_g: np.ndarray, fs: float) -> pa.Table:
    sig = np.asarray(signal_g)
    if sig.ndim != 2 or sig.shape[1] != 3:
        raise InputError(f"a session must be an (n, 3) array, got shape {sig.shape}")
    if not (fs > 0 and math.isfinite(fs)):
        raise InputError(f"sample rate {fs} must be positive")
    sig = sig.astype(np.float32, copy=False)
    t = np.round(np.arange(sig.shape[0], dtype=np.float64) / fs, 9)
    return pa.table({"time_s": t, **{c: sig[:, j] for j, c in enumerate(CHANNELS)}})


# Unquoted header (the contract's exact text) and large batches (fewer, bigger writes).
_WRITE_OPTIONS = pacsv.WriteOptions(quoting_style="none", quoting_header="none", batch_size=1 << 16)


def session_csv_bytes(signal_g: np.ndarray, fs: float) -> bytes:
    """The CSV text of one session, as :func:`write_session_csv` writes it.

    Args:
        signal_g: (n, 3) acceleration in g.
        fs: sample rate in Hz.

    Returns:
        The file's bytes.
    """
    sink = pa.BufferOutputStream()
    pacsv.write_csv(_session_table(signal_g, fs), sink, write_options=_WRITE_OPTIONS)
    return sink.getvalue().to_pybytes()


def write_session_csv(path: str | Path, signal_g: np.ndarray, fs: float) -> None:
    """Write one session CSV atomically (:func:`brakedist.io.atomic_write`).

    Args:
        path: the target file.
        signal_g: (n, 3) acceleration in g (stored as float32).
        fs: sample rate in Hz; ``time_s`` is ``round(arange(n) / fs, 9)``.
    """
    table = _session_table(signal_g, fs)
    atomic_write(path, lambda fh: pacsv.write_csv(table, fh, write_options=_WRITE_OPTIONS))


def _iter_signals(
    entries: Sequence[SessionEntry],
    signals: Iterable[tuple[str, np.ndarray]] | Callable[[str], np.ndarray],
) -> Iterator[tuple[SessionEntry, np.ndarray]]:
    by_file = {e.file: e for e in entries}
    if len(by_file) != len(entries):
        raise InputError("duplicate file names in the entries")
    if callable(signals):
        for e in entries:
            yield e, signals(e.file)
        return
    done: set[str] = set()
    for name, arr in signals:
        if name not in by_file:
            raise InputError(f"signal for {name!r}, which no entry names")
        if name in done:
            raise InputError(f"second signal for {name!r}")
        done.add(name)
        yield by_file[name], arr
    missing = [e.file for e in entries if e.file not in done]
    if missing:
        raise InputError(f"no signal for {len(missing)} entries, first {missing[0]!r}")


def write_dataset(
    out_dir: str | Path,
    entries: list[SessionEntry],
    signals: Iterable[tuple[str, np.ndarray]] | Callable[[str], np.ndarray],
    fs: float,
    truth: list[TruthRow] | None = None,
    zip: bool = False,
    force: bool = False,
    extra: dict[str, str] | None = None,
) -> Path:
    """Write a whole data set in the contract's layout, all or nothing.

    Everything is built in a hidden sibling folder and renamed into place at the end,
    so a crash leaves either the old data set or the new one, never a mix.

    Args:
        out_dir: the data set folder to create.
        entries: one entry per session (written as data_entry.csv, with the surface column).
        signals: (file, array (n, 3)) pairs in any order, consumed one at a time so the
            producer can generate and free each session in turn; or a callable
            ``file -> array`` called once per entry, in entry order.
        fs: sample rate in Hz of every session.
        truth: rows of truth.csv, or None to write none.
        zip: store the sessions in brake_data_csv.zip instead of brake_data_csv/.
        force: replace an existing non-empty out_dir (only once the new one is complete).
        extra: more text files of the data set (name -> text), written before the rename,
            so they arrive with it (simulate's ``simulation.json``).

    Returns:
        The data set folder.

    Raises:
        InputError: out_dir is a file, not empty (without force), being written by another
            process, or cannot be written.
    """
    out_dir = Path(out_dir)
    with claim_output(out_dir, force):
        try:
            return _write_dataset(out_dir, entries, signals, fs, truth, zip, extra or {})
        except OSError as err:  # a read-only folder, a full disk: one line, not a traceback
            raise _cannot_write(err, out_dir) from None


def _cannot_write(err: OSError, out_dir: Path) -> InputError:
    return InputError(
        f"cannot write the data set here ({err.strerror or type(err).__name__})", out_dir
    )


#: Folders this process has claimed (device, inode): a writer that claims a folder and
#: then calls another that claims it again (simulate, then write_dataset) holds one lock.
_CLAIMED: set[tuple[int, int]] = set()


def _lock_claimed(fd: int, inode: int, out_dir: Path) -> None:
    """Lock the folder open on ``fd``, or refuse: another writer holds it, or swapped it."""
    busy = InputError(
        "another brakedist process is writing this data set; wait for it or use another folder",
        out_dir,
    )
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise busy from None
    try:
        now = os.stat(out_dir).st_ino
    except FileNotFoundError:  # between the two renames of another writer's swap
        raise busy from None
    if now != inode:  # another writer finished and put its data set in the folder's place
        raise InputError("exists and is not empty (pass force to replace it)", out_dir)


@contextmanager
def claim_output(out_dir: str | Path, force: bool = False) -> Iterator[Path]:
    """Hold a data set's destination folder for one writer, from the first check to the end.

    The folder is created if absent and locked (an exclusive, non-blocking ``flock`` on
    the folder itself, dropped by the kernel if the process dies); a folder another
    process holds is refused at once, and so is one that is not empty unless ``force``.
    A folder created here is removed again if the write fails before filling it.

    Args:
        out_dir: the data set folder.
        force: an existing, non-empty data set may be replaced.

    Yields:
        The folder.

    Raises:
        InputError: not a folder, not empty, held by another writer, or not creatable.
    """
    out_dir = Path(out_dir)
    fd, created = _create_and_open(out_dir)
    key, held = None, fd is None
    try:
        if fd is not None:
            key = _hold(fd, out_dir)
            held = True
        if not created and any(out_dir.iterdir()) and not force:
            raise InputError("exists and is not empty (pass force to replace it)", out_dir)
        yield out_dir
    except BaseException:
        if created and held:
            try:
                out_dir.rmdir()  # only if still empty: never a data set that got there
            except OSError:
                pass
        raise
    finally:
        if key is not None:
            _CLAIMED.discard(key)
        if fd is not None:
            os.close(fd)  # drops the lock


def _create_and_open(out_dir: Path) -> tuple[int | None, bool]:
    """The folder, created if absent, and opened: ``(descriptor, whether created here)``;
    no descriptor where folders cannot be locked."""
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError("exists and is not a folder", out_dir)
    created = False
    try:
        if not out_dir.is_dir():
            out_dir.parent.mkdir(parents=True, exist_ok=True)
            try:
                out_dir.mkdir()
                created = True
            except FileExistsError:  # another writer made it just now: its lock decides
                pass
        fd = os.open(out_dir, os.O_RDONLY) if fcntl is not None else None
    except OSError as err:
        raise _cannot_write(err, out_dir) from None
    return fd, created


def _hold(fd: int, out_dir: Path) -> tuple[int, int] | None:
    """Lock the folder open on ``fd`` and mark it claimed: its key in ``_CLAIMED``, or None
    where this process holds it already (further up this call)."""
    st = os.fstat(fd)
    key = (st.st_dev, st.st_ino)
    if key in _CLAIMED:
        return None
    _lock_claimed(fd, st.st_ino, out_dir)
    _CLAIMED.add(key)
    return key


_TMP_TAG, _OLD_TAG = ".tmp-", ".old-"


def _lock_dir(path: Path) -> int | None:
    """Hold an exclusive ``flock`` on a folder; the kernel drops it when the process dies.

    Returns:
        The descriptor to close when done, or None where folders cannot be locked.
    """
    if fcntl is None:
        return None
    fd = os.open(path, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)
    return fd


def _unlock(fd: int | None) -> None:
    if fd is not None:
        os.close(fd)


def _abandoned(path: Path) -> bool:
    """Whether a hidden temp folder was left by a writer that is gone (its lock is free)."""
    if fcntl is None:  # no locks: trust only age
        try:
            return time.time() - path.stat().st_mtime > 86400
        except OSError:
            return False
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False  # a live writer holds it
    finally:
        os.close(fd)
    # Free, but a writer could be between mkdtemp and its flock: leave the very young.
    try:
        return time.time() - path.stat().st_mtime > 10
    except OSError:
        return False


def _clean_abandoned(out_dir: Path) -> None:
    """Remove the temp folders a killed ``write_dataset`` into ``out_dir`` left behind.

    ``.NAME.tmp-*`` (a data set half written) always goes; ``.NAME.old-*`` (the previous
    data set, moved aside during a swap) only once ``out_dir`` exists again, so a kill
    between the two renames of a swap never loses the old data set.
    """
    pattern = f".{glob.escape(out_dir.name)}"
    for tag in (_TMP_TAG, _OLD_TAG):
        if tag == _OLD_TAG and not out_dir.is_dir():
            continue
        for cand in out_dir.parent.glob(f"{pattern}{tag}*"):
            if cand.is_dir() and not cand.is_symlink() and _abandoned(cand):
                shutil.rmtree(cand, ignore_errors=True)


def _check_session_size(size: int, name: str) -> None:
    """A session CSV the reader would refuse is not written: the whole data set is dropped."""
    cap = max_session_bytes()
    if size > cap:
        raise InputError(too_big(size, cap, "session CSV") + ": not written", name)


def _write_sessions(
    tmp: Path,
    entries: list[SessionEntry],
    signals: Iterable[tuple[str, np.ndarray]] | Callable[[str], np.ndarray],
    fs: float,
    zip: bool,
) -> None:
    """Every session's CSV into ``tmp``: a folder of them, or one zip."""
    zf = None
    if zip:
        # Deflate level 1: float text still shrinks ~2x at a fraction of level 6's cost.
        zf = zipfile.ZipFile(
            tmp / f"{SESSIONS_DIR}.zip", "w", zipfile.ZIP_DEFLATED, compresslevel=1
        )
    else:
        (tmp / SESSIONS_DIR).mkdir()
    try:
        for e, arr in _iter_signals(entries, signals):
            n = int(np.shape(arr)[0])
            if e.valid_stop > n:
                raise InputError(f"valid_stop {e.valid_stop} beyond the {n} rows", e.file)
            if zf is not None:
                data = session_csv_bytes(arr, fs)
                _check_session_size(len(data), e.file)
                zf.writestr(f"{SESSIONS_DIR}/{e.file}", data)
            else:
                dest = tmp / SESSIONS_DIR / e.file
                dest.parent.mkdir(parents=True, exist_ok=True)
                write_session_csv(dest, arr, fs)
                _check_session_size(dest.stat().st_size, e.file)
            del arr  # let the producer's array go before the next one is made
    finally:
        if zf is not None:
            zf.close()


def _swap_into_place(tmp: Path, out_dir: Path) -> None:
    """Rename the finished ``tmp`` to ``out_dir``; an old data set there is moved aside
    first (into a locked hidden sibling) and removed after."""
    if out_dir.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}{_OLD_TAG}", dir=out_dir.parent))
        old_held = _lock_dir(old)
        try:
            os.replace(out_dir, old / "d")
            os.replace(tmp, out_dir)
            shutil.rmtree(old, ignore_errors=True)
        finally:
            _unlock(old_held)
    else:
        os.replace(tmp, out_dir)


def _write_dataset(
    out_dir: Path,
    entries: list[SessionEntry],
    signals: Iterable[tuple[str, np.ndarray]] | Callable[[str], np.ndarray],
    fs: float,
    truth: list[TruthRow] | None,
    zip: bool,
    extra: dict[str, str],
) -> Path:
    """write_dataset's body: build in a locked hidden sibling, then rename into place."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    _clean_abandoned(out_dir)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}{_TMP_TAG}", dir=out_dir.parent))
    held = None
    try:
        # Held until the rename: the next writer's clean-up knows this folder is alive.
        held = _lock_dir(tmp)
        os.chmod(tmp, default_mode(folder=True))
        (tmp / "data_entry.csv").write_text(entry_csv_text(entries))
        if truth is not None:
            (tmp / "truth.csv").write_text(truth_csv_text(truth))
        for name, text in extra.items():
            (tmp / name).write_text(text)
        _write_sessions(tmp, entries, signals, fs, zip)
        _swap_into_place(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        _unlock(held)
    return out_dir
