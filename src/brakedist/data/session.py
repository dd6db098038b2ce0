"""One session: the contract's CSV (or a recording) parsed to ``(n, 3)`` g and a rate.

:func:`read_session_csv` parses ``time_s,ax_g,ay_g,az_g`` with Arrow and finds the first
bad row the slow way only on the error path; :func:`read_session` picks a recording
reader (:mod:`brakedist.data.formats`) by the file's suffix. :class:`SessionSource` and
:func:`load_session` find a data set's session files in its folder or zip and read each
through the content-keyed cache.
"""

from __future__ import annotations

import io
import os
import threading
import zipfile
from collections.abc import Sequence
from pathlib import Path, PurePosixPath

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from brakedist.data import cache, formats
from brakedist.data.layout import (
    CHANNELS,
    MAX_SESSION_LINE_BYTES,
    SESSION_HEADER,
    SessionEntry,
    check_member_name,
    max_session_bytes,
    rate_from_clock,
    read_file_capped,
    read_member_capped,
    too_big,
)
from brakedist.errors import InputError, excerpt

# ---- session CSVs -------------------------------------------------------------------

_SESSION_TYPES = {"time_s": pa.float64(), **{c: pa.float32() for c in CHANNELS}}
#: Session CSVs above this size are parsed on Arrow's thread pool (below it, one block or
#: two, threads gain nothing).
_THREADED_BYTES = 4 << 20


def _locate_bad_row(data: bytes | bytearray, display: str) -> InputError:
    """Find the first unparseable row the slow way (only on the error path).

    Lines are visited one at a time (never a list of millions of them), and a line longer
    than ``MAX_SESSION_LINE_BYTES`` is reported by its length rather than parsed or quoted.
    """
    ends_with_newline = data.endswith(b"\n")
    lines = iter(io.BytesIO(data))
    next(lines, None)  # the header, already checked
    prev: bytes | None = None
    i = 0
    for nxt in lines:
        if prev is not None:
            err = _check_line(prev, i, False, display)
            if err is not None:
                return err
        prev, i = nxt, i + 1
    if prev is not None:
        err = _check_line(prev, i, not ends_with_newline, display)
        if err is not None:
            return err
    return InputError("cannot parse as CSV", display)


def _check_line(raw: bytes, i: int, truncated: bool, display: str) -> InputError | None:
    """The problem with one session row (``i`` 1-based, header not counted), if any."""
    line = raw.rstrip(b"\n").rstrip(b"\r")
    if len(line) > MAX_SESSION_LINE_BYTES:
        return InputError(
            f"line of {len(line):,} bytes is longer than the limit of {MAX_SESSION_LINE_BYTES}",
            display,
            i,
        )
    fields = line.split(b",")
    if len(fields) != len(SESSION_HEADER):
        if truncated:
            return InputError(
                f"truncated file: last row has {len(fields)} of 4 columns", display, i
            )
        if line == b"":
            return InputError("empty line", display, i)
        return InputError(f"expected 4 columns, found {len(fields)}", display, i)
    for name, f in zip(SESSION_HEADER, fields, strict=True):
        try:
            float(f)
        except ValueError:
            return InputError(f"{name} {excerpt(f.strip())} is not a number", display, i)
    return None


def _is_binary(head: bytes | bytearray) -> bool:
    """NUL bytes, or mostly non-text bytes, in the first block: a recording, not a CSV."""
    if b"\x00" in head:
        return True
    if len(head) < 256:
        return False  # too little to judge by proportions (a BOM alone is 3 of 4 bytes)
    text = bytes(range(32, 127)) + b"\t\n\r"
    return len(head.translate(None, text)) > len(head) // 10


def read_session_csv(source: str | Path | bytes, name: str) -> tuple[np.ndarray, float]:
    """Parse one session CSV (header ``time_s,ax_g,ay_g,az_g``).

    Args:
        source: a path, or the file's bytes (a bytearray is parsed in place, not copied).
        name: how to name the file in errors.

    Returns:
        (signal, fs): C-contiguous float32 array (n, 3) in g, and the sample rate in Hz
        estimated over the whole clock, (n - 1) / (t_last - t_first), snapped to a whole
        number of Hz when within 1 ppm of one.

    Raises:
        InputError: bad header, text/NaN/inf in numbers, empty or truncated file,
            fewer than 2 rows, non-monotonic or non-uniform clock; naming the row. Also a
            binary file, CR-only line endings, a line over ``MAX_SESSION_LINE_BYTES`` and a file
            over :func:`max_session_bytes`.
    """
    data = _session_bytes(source, name)
    _check_text(data, name)
    _check_header(data, name)
    table = _parse_rows(data, name)
    n = table.num_rows
    if n < 2:
        raise InputError(f"{n} data row(s): need at least 2 to read the sample rate", name)
    t, sig = _columns(table)
    del table
    _check_finite(t, sig, name)
    return sig, rate_from_clock(t, name)


def _session_bytes(source: str | Path | bytes, name: str) -> bytes | bytearray:
    """The file's bytes: as given (a bytearray is not copied), or read under the cap."""
    if isinstance(source, bytes | bytearray):
        return source
    if isinstance(source, memoryview):
        return bytes(source)
    return read_file_capped(Path(source), max_session_bytes(), name, "session CSV")


def _check_text(data: bytes | bytearray, name: str) -> None:
    """Something to read, and text: not empty, not a recording's binary."""
    if len(data) <= 65536 and not bytes(data).strip():
        raise InputError("empty file", name)
    if _is_binary(data[:4096]):
        raise InputError("binary content, not a CSV text file (time_s,ax_g,ay_g,az_g)", name)


def _check_header(data: bytes | bytearray, name: str) -> None:
    """The first line is the contract's header; else why not (CR-only line ends, a first
    line over ``MAX_SESSION_LINE_BYTES``, other columns)."""
    nl = data.find(b"\n", 0, MAX_SESSION_LINE_BYTES + 2)
    if nl < 0:
        if len(data) > MAX_SESSION_LINE_BYTES + 1:
            if b"\r" in data[: MAX_SESSION_LINE_BYTES + 2]:
                raise InputError(
                    "lines end in CR only (classic Mac OS): save the file with LF or CRLF "
                    "line endings",
                    name,
                )
            raise InputError(
                f"first line is longer than the limit of {MAX_SESSION_LINE_BYTES} bytes "
                f"(header must be {','.join(SESSION_HEADER)})",
                name,
            )
        nl = len(data)
    head = bytes(data[:nl]).decode("utf-8-sig", errors="replace")
    cols = tuple(c.strip().strip('"') for c in head.strip().split(","))
    if cols != SESSION_HEADER:
        if "\r" in head.rstrip("\r"):
            raise InputError(
                "lines end in CR only (classic Mac OS): save the file with LF or CRLF line endings",
                name,
            )
        raise InputError(
            f"header must be {','.join(SESSION_HEADER)}, found {excerpt(head.strip())}", name
        )


def _parse_rows(data: bytes | bytearray, name: str) -> pa.Table:
    """The data rows, parsed by Arrow as numbers; a bad one is located and named."""
    # Small files are parsed on this thread: Arrow's thread pool is then never started,
    # so no worker thread can still be running while the interpreter exits after an error
    # (an abort, exit 134, about one run in ten otherwise). Big files keep the pool.
    threads = len(data) > _THREADED_BYTES
    try:
        return pacsv.read_csv(
            pa.py_buffer(data),
            read_options=pacsv.ReadOptions(
                skip_rows=1, column_names=list(SESSION_HEADER), use_threads=threads
            ),
            parse_options=pacsv.ParseOptions(ignore_empty_lines=False),
            convert_options=pacsv.ConvertOptions(column_types=_SESSION_TYPES, null_values=[]),
        )
    except pa.ArrowInvalid:
        raise _locate_bad_row(data, name) from None


def _columns(table: pa.Table) -> tuple[np.ndarray, np.ndarray]:
    """``(t, sig)``: the clock, and the three axes as one C-contiguous (n, 3) float32."""
    n = table.num_rows
    t = table.column(0).to_numpy()
    sig = np.empty((n, 3), dtype=np.float32)
    for j in range(3):
        # Chunk by chunk, zero-copy views of Arrow's buffers: one copy into (n, 3), not two.
        a = 0
        for chunk in table.column(j + 1).chunks:
            m = len(chunk)
            sig[a : a + m, j] = chunk.to_numpy(zero_copy_only=True)
            a += m
    return t, sig


def _check_finite(t: np.ndarray, sig: np.ndarray, name: str) -> None:
    """Every value finite, naming the first row that is not."""
    # Values beyond float32's range arrive here as inf, next to genuine nan/inf.
    if not np.isfinite(t).all():
        r = int(np.argmin(np.isfinite(t)))
        raise InputError(f"time_s is {t[r]} (must be finite)", name, r + 1)
    finite = np.isfinite(sig)
    if not finite.all():
        r, c = np.argwhere(~finite)[0]
        raise InputError(
            f"{CHANNELS[c]} is {sig[r, c]} (NaN, inf, or beyond float32 range)", name, int(r) + 1
        )


def read_session(source: str | Path | bytes, name: str) -> tuple[np.ndarray, float]:
    """One session file by its name's suffix: a recording (``.mf4``, ``.mdf``, ``.tdms``,
    ``.wav``; see :mod:`brakedist.data.formats`) or the contract's CSV.

    Args:
        source: a path, or the file's bytes.
        name: the file's name (its suffix picks the reader), used in errors.

    Returns:
        ``(signal, fs)`` as :func:`read_session_csv`.
    """
    if not formats.is_recording(name):
        return read_session_csv(source, name)
    if not isinstance(source, bytes | bytearray | memoryview):
        source = read_file_capped(Path(source), max_session_bytes(), name, "session file")
    return formats.read_recording(bytes(source), name)


def open_zip(path: Path) -> zipfile.ZipFile:
    """Open a zip, or one clear line for a damaged one."""
    try:
        return zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:
        raise InputError(f"not a readable zip ({excerpt(str(err), 100)})", path) from None


class SessionSource:
    """Where the session CSVs live: a folder, or a zip (standalone or inside the folder)."""

    def __init__(self, display_root: str, root_real: Path):
        self.display_root = display_root
        self.root_real = root_real  # every session file must resolve inside it
        self.folder: Path | None = None
        self.zip: zipfile.ZipFile | None = None
        self.zip_path: Path | None = None
        self.zip_stat: os.stat_result | None = None
        self.members: dict[str, zipfile.ZipInfo] = {}
        self.lock = threading.Lock()

    def open_zip(self, zpath: Path, prefixes: Sequence[str]) -> None:
        self.zip = open_zip(zpath)
        self.zip_path = zpath
        self.zip_stat = zpath.stat()
        for info in self.zip.infolist():
            check_member_name(info.filename, str(zpath))
        for info in self.zip.infolist():
            if info.is_dir():
                continue
            for p in prefixes:
                if info.filename.startswith(p):
                    self.members.setdefault(info.filename[len(p) :], info)

    def close(self) -> None:
        if self.zip is not None:
            self.zip.close()


def find_zip_prefix(zf: zipfile.ZipFile, zpath: Path) -> str:
    """The folder inside a data-set zip that holds data_entry.csv ('' or 'NAME/')."""
    cands = [n for n in zf.namelist() if PurePosixPath(n).name == "data_entry.csv"]
    if not cands:
        raise InputError("no data_entry.csv inside the zip", zpath)
    best = min(cands, key=lambda n: n.count("/"))
    return best[: -len("data_entry.csv")]


def load_session(
    src: SessionSource, e: SessionEntry, store: cache.SessionCache, entry_display: str, row: int
) -> tuple[np.ndarray, float]:
    """One session from the cache, or parsed (and cached) on a miss."""
    if src.folder is not None:
        return _load_from_folder(src, e, store, entry_display, row)
    return _load_from_zip(src, e, store, entry_display, row)


def _session_file(src: SessionSource, e: SessionEntry, entry_display: str, row: int):
    """``(path, stat)`` of entry ``e``'s file in the folder: there, a file, and inside the
    data set."""
    assert src.folder is not None
    link = src.folder / e.file
    try:
        path = link.resolve(strict=True)
        st = path.stat()
    except FileNotFoundError:
        raise InputError(
            f"{excerpt(e.file)} is missing from {src.folder}", entry_display, row
        ) from None
    except (OSError, RuntimeError) as err:  # a link loop, a permission
        msg = getattr(err, "strerror", None) or "a link loop"
        raise InputError(
            f"{excerpt(e.file)} cannot be opened ({msg})", entry_display, row
        ) from None
    # A link may point anywhere; following it out of the data set would let a data
    # set read (and our error lines quote) any file. The target is never named.
    if not path.is_relative_to(src.root_real):
        raise InputError(
            f"{excerpt(e.file)} is a link that leads outside the data set; refused",
            entry_display,
            row,
        )
    if not path.is_file():
        raise InputError(f"{excerpt(e.file)} is not a file", entry_display, row)
    return path, st


def _load_from_folder(
    src: SessionSource, e: SessionEntry, store: cache.SessionCache, entry_display: str, row: int
) -> tuple[np.ndarray, float]:
    """A folder's session: by its stat from the cache, else by its bytes' hash, else parsed."""
    assert src.folder is not None
    cap = max_session_bytes()
    display = str(src.folder / e.file)
    path, st = _session_file(src, e, entry_display, row)
    if st.st_size > cap:
        raise InputError(too_big(st.st_size, cap, "session CSV"), display)
    key = store.lookup_stat(path, st)
    if key is not None:
        hit = store.get(key)
        if hit is not None:
            return hit
    data = read_file_capped(path, cap, display, "session CSV")
    key = cache.key_for_bytes(data)
    hit = store.get(key)
    if hit is None:
        arr, fs = read_session(data, display)
        del data
        hit = store.put(key, arr, fs), fs
    store.remember_stat(path, st, key)
    return hit


def _load_from_zip(
    src: SessionSource, e: SessionEntry, store: cache.SessionCache, entry_display: str, row: int
) -> tuple[np.ndarray, float]:
    """A zip member's session: from the cache by the member's place and size, else parsed."""
    cap = max_session_bytes()
    assert src.zip is not None and src.zip_path is not None and src.zip_stat is not None
    info = src.members.get(e.file)
    if info is None:
        raise InputError(f"{excerpt(e.file)} is missing from {src.zip_path}", entry_display, row)
    display = f"{src.zip_path}:{info.filename}"
    if info.file_size > cap:  # before the cache: a bomb costs nothing, not even a lookup
        raise InputError(too_big(info.file_size, cap, "session CSV") + " once inflated", display)
    key = cache.key_for_zip_member(src.zip_path, src.zip_stat, info)
    hit = store.get(key)
    if hit is not None:
        return hit
    with src.lock:  # one reader at a time on the shared zip file handle
        data = read_member_capped(src.zip, info, cap, display, "session CSV")
    arr, fs = read_session(data, display)
    del data
    return store.put(key, arr, fs), fs


def display_of(src: SessionSource, e: SessionEntry) -> str:
    """How errors name entry ``e``'s session file (a path, or ``ZIP:member``)."""
    if src.folder is not None:
        return str(src.folder / e.file)
    info = src.members.get(e.file)
    return f"{src.zip_path}:{info.filename if info else e.file}"
