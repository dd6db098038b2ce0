"""Binary cache of parsed session CSVs.

A 25 kHz session of 10 s is about 17 MB of CSV text and 4.5 MB of float32; parsing the
text is the slow part of every run, so each parsed session is stored once as a ``.npy``
file (memory-mapped on load) plus a tiny JSON sidecar with the sample rate and shape.

Keys:
- loose files: the SHA-256 of the CSV bytes (plus the cache format version), so a
  renamed or copied file still hits and a changed one never does. To avoid re-hashing
  on every load, a small stat index (absolute path, size, mtime_ns -> key) is kept, like
  git's index; an entry is trusted only when the file's mtime is at least
  ``RACY_NS`` older than the moment it was hashed (git's "racily clean" rule: a file
  rewritten within the same clock tick, at the same size, would otherwise look unchanged).
- zip members: the member's name, CRC-32 and size plus the zip's own path, size and
  mtime, which need no decompression to compute.

Every file is written atomically (temporary file in the same folder, then
``os.replace``), and the JSON sidecar is written last: an entry without its sidecar is
incomplete and never trusted. A session that fails to parse is never written.

The cache heals: an index or a sidecar that is not what we write (unreadable JSON, or
valid JSON of the wrong types) is discarded with one :class:`BrakedistWarning` and
rebuilt from the source files; it never causes a traceback.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import threading
import time
import warnings
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from brakedist.errors import BrakedistWarning
from brakedist.io import atomic_write

#: ``np.load`` parses an ``.npy`` header with ``ast.literal_eval``, and CPython 3.11's AST
#: constructor keeps one shared depth counter: two threads parsing at once can end it
#: unbalanced and raise "SystemError: AST constructor recursion depth mismatch" (CPython
#: gh-106905). Sessions load on a thread pool, so header reads take this lock; they are
#: a few hundred bytes each (the arrays themselves are memory-mapped, outside it).
_NPY_HEADER_LOCK = threading.Lock()


def _open_npy(path: Path) -> np.ndarray:
    with _NPY_HEADER_LOCK:
        return np.load(path, mmap_mode="r", allow_pickle=False)


#: Bump when the stored layout or the parser's semantics change: old entries then miss.
CACHE_VERSION = 1

#: A stat-index entry is trusted only if the file was last modified this long before it
#: was hashed (covers coarse mtime clocks: ext4's jiffy tick, FAT's 2 s, NFS).
RACY_NS = 2_000_000_000


def default_cache_dir() -> Path:
    """The cache folder: ``$BRAKEDIST_CACHE`` if set, else ``~/.cache/brakedist``."""
    env = os.environ.get("BRAKEDIST_CACHE")
    if env:
        return Path(env).expanduser()
    return Path.home() / ".cache" / "brakedist"


def key_for_bytes(data: bytes | memoryview) -> str:
    """Content key of a loose CSV file.

    Args:
        data: the file's bytes.

    Returns:
        A hex digest that changes with the content or the cache format version.
    """
    h = hashlib.sha256(f"brakedist-cache-v{CACHE_VERSION}\n".encode())
    h.update(data)
    return h.hexdigest()[:40]


def digest_of(sample_rate: float, entries: Sequence[Any], signals: Sequence[np.ndarray]) -> str:
    """Digest of a loaded data set: its sample rate, every entry and every session's samples.

    Args:
        sample_rate: Hz.
        entries: data_entry.csv rows (their ``repr`` is hashed: every field, exactly).
        signals: the sessions' arrays, in entry order.

    Returns:
        A 40-digit hex string.
    """
    h = hashlib.sha256(b"brakedist-dataset-v1\n")
    h.update(f"{sample_rate!r}\n".encode())
    for e, sig in zip(entries, signals, strict=True):
        h.update(repr(e).encode())
        h.update(f"{sig.shape}".encode())
        h.update(memoryview(np.ascontiguousarray(sig)).cast("B"))
    return h.hexdigest()[:40]


def key_for_zip_member(zip_path: Path, zip_stat: os.stat_result, info: zipfile.ZipInfo) -> str:
    """Key of a zip member from metadata only (no decompression).

    Args:
        zip_path: the zip file.
        zip_stat: ``os.stat`` of the zip file.
        info: the member's entry in the zip's central directory.

    Returns:
        A hex digest over the member's name, CRC-32 and size and the zip's stat.
    """
    ident = (
        f"brakedist-cache-v{CACHE_VERSION}\nzip\n{Path(zip_path).resolve()}\n"
        f"{zip_stat.st_size}\n{zip_stat.st_mtime_ns}\n{info.filename}\n{info.CRC}\n"
        f"{info.file_size}\n"
    )
    return hashlib.sha256(ident.encode()).hexdigest()[:40]


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _valid_stat_entry(key: Any, entry: Any) -> bool:
    """An index entry as ``remember_stat`` writes it: path -> [size, mtime, hashed, key]."""
    return (
        isinstance(key, str)
        and isinstance(entry, list)
        and len(entry) == 4
        and all(_is_int(v) and v >= 0 for v in entry[:3])
        and isinstance(entry[3], str)
        and len(entry[3]) == 40
        and all(c in "0123456789abcdef" for c in entry[3])
    )


def _valid_sidecar(meta: Any) -> bool:
    """A sidecar as ``put`` writes it: version, finite positive fs, a 2-D shape."""
    if not isinstance(meta, dict) or meta.get("version") != CACHE_VERSION:
        return False
    fs, shape = meta.get("fs"), meta.get("shape")
    return (
        isinstance(fs, int | float)
        and not isinstance(fs, bool)
        and math.isfinite(fs)
        and fs > 0
        and isinstance(shape, list)
        and len(shape) == 2
        and all(_is_int(n) and n >= 0 for n in shape)
        and shape[1] == 3
    )


class SessionCache:
    """Parsed sessions on disk, keyed by content.

    Args:
        cache_dir: the cache folder; None means :func:`default_cache_dir`.
    """

    def __init__(self, cache_dir: str | Path | None = None):
        base = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
        self.root = base / f"v{CACHE_VERSION}"
        self._index_path = self.root / "stat-index.json"
        self._index: dict[str, list] | None = None
        self._dirty: dict[str, list] = {}
        self.writable = True
        self._warned: set[str] = set()

    def _warn(self, kind: str, message: str) -> None:
        """One warning per kind of damage per cache object (not one per session)."""
        if kind not in self._warned:
            self._warned.add(kind)
            warnings.warn(message, BrakedistWarning, stacklevel=3)

    # ---- stat index -----------------------------------------------------------------

    def _read_index_file(self) -> dict[str, list]:
        """The index on disk, its bad entries dropped (and the damage warned about once)."""
        try:
            text = self._index_path.read_text()
        except (OSError, ValueError):
            return {}  # none yet (or unreadable): every file is simply hashed again
        try:
            raw = json.loads(text)
        except ValueError:
            raw = None
        if not isinstance(raw, dict):
            self._warn(
                "index", f"session cache: damaged index {self._index_path} discarded; rebuilding"
            )
            return {}
        good = {k: v for k, v in raw.items() if _valid_stat_entry(k, v)}
        if len(good) != len(raw):
            self._warn(
                "index",
                f"session cache: {len(raw) - len(good)} damaged entries of the index "
                f"{self._index_path} discarded; rebuilding",
            )
        return good

    def _load_index(self) -> dict[str, list]:
        if self._index is None:
            self._index = self._read_index_file()
        return self._index

    def lookup_stat(self, path: Path, st: os.stat_result) -> str | None:
        """The key recorded for ``path`` if its stat is unchanged and not racy.

        Args:
            path: an absolute file path.
            st: its current ``os.stat``.

        Returns:
            The content key, or None when the file must be hashed.
        """
        entry = self._load_index().get(str(path))
        if entry is None:
            return None
        size, mtime_ns, hashed_ns, key = entry  # validated when the index was read
        if size != st.st_size or mtime_ns != st.st_mtime_ns:
            return None
        if hashed_ns - mtime_ns < RACY_NS:
            return None  # racily clean: could have changed within the same mtime tick
        return key

    def remember_stat(self, path: Path, st: os.stat_result, key: str) -> None:
        """Record that ``path`` with this stat has content key ``key`` (saved by flush).

        Args:
            path: an absolute file path.
            st: its ``os.stat`` taken before its bytes were read.
            key: the content key of those bytes.
        """
        entry = [st.st_size, st.st_mtime_ns, time.time_ns(), key]
        self._load_index()[str(path)] = entry
        self._dirty[str(path)] = entry

    def flush(self) -> None:
        """Merge this process's new stat entries into the index file, atomically."""
        if not self._dirty or not self.writable:
            return
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            # Merge with what other processes wrote meanwhile (damaged entries dropped, so
            # a rewrite also repairs the file).
            on_disk = self._read_index_file()
            on_disk.update(self._dirty)
            data = json.dumps(on_disk, separators=(",", ":")).encode()
            atomic_write(self._index_path, data)
            self._dirty.clear()
        except OSError:
            pass  # an unwritable index only costs a re-hash next time

    # ---- entries ----------------------------------------------------------------------

    def paths(self, key: str) -> tuple[Path, Path]:
        """The ``.npy`` and ``.json`` paths of an entry.

        Args:
            key: the entry's key.

        Returns:
            (array path, sidecar path).
        """
        return self.root / f"{key}.npy", self.root / f"{key}.json"

    def get(self, key: str) -> tuple[np.ndarray, float] | None:
        """A cached session, memory-mapped read-only, or None on a miss or a broken entry.

        Args:
            key: the entry's key.

        Returns:
            (array (n, 3) float32, sample rate in Hz), or None.
        """
        npy, meta_path = self.paths(key)
        try:
            text = meta_path.read_text()
        except (OSError, ValueError):
            return None  # a miss, or an entry whose sidecar never landed: incomplete
        try:
            meta = json.loads(text)
        except ValueError:
            meta = None
        arr = None
        if _valid_sidecar(meta):
            try:
                arr = _open_npy(npy)
            except (OSError, ValueError, EOFError):
                arr = None
        if arr is None or list(arr.shape) != meta["shape"] or arr.dtype != np.float32:
            self._discard(key)
            return None
        return arr, float(meta["fs"])

    def _discard(self, key: str) -> None:
        """Remove a damaged entry (sidecar first: the entry is then incomplete, never used)."""
        self._warn(
            "entry",
            f"session cache: damaged entry {key} in {self.root} discarded; rebuilding",
        )
        npy, meta_path = self.paths(key)
        for p in (meta_path, npy):
            try:
                p.unlink()
            except OSError:
                pass

    def put(self, key: str, array: np.ndarray, fs: float) -> np.ndarray:
        """Store a parsed session and return it memory-mapped from the cache.

        Args:
            key: the entry's key.
            array: the session, (n, 3) float32.
            fs: its sample rate in Hz.

        Returns:
            The stored array, memory-mapped; ``array`` itself if the cache is unwritable.
        """
        npy, meta_path = self.paths(key)
        meta = {"version": CACHE_VERSION, "fs": fs, "shape": list(array.shape), "dtype": "float32"}
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            atomic_write(npy, lambda fh: np.save(fh, array, allow_pickle=False))
            # The sidecar goes last: its presence marks the entry complete.
            atomic_write(meta_path, json.dumps(meta))
        except OSError:
            self.writable = False
            return array
        return _open_npy(npy)

    def entries(self) -> list[str]:
        """Keys of all complete entries (for tests and housekeeping).

        Returns:
            Sorted keys.
        """
        if not self.root.is_dir():
            return []
        return sorted(p.stem for p in self.root.glob("*.json") if p.name != "stat-index.json")
