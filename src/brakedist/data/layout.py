"""The data contract (DESIGN section 2): reading, writing and loading data sets.

```
DATASET/
  data_entry.csv           label_ft,file,valid_start,valid_stop,speed_mph[,surface]
  brake_data_csv/          or brake_data_csv.zip holding the same files
    <session>.csv          time_s,ax_g,ay_g,az_g
  truth.csv                simulator only
```

Row numbers in errors are 1-based data rows (the header is not counted), so session
row ``r`` is sample index ``r - 1`` and ``valid_start``/``valid_stop`` are 0-based.
Every problem raises :class:`~brakedist.errors.InputError`.

Hostile input is bounded (see the limits below): no file is read past its cap, a zip
member is inflated in chunks and never past its cap, error lines quote at most a short
excerpt of the input, and every file of a data set must resolve inside its folder.
"""

from __future__ import annotations

import csv
import glob
import io
import math
import os
import shutil
import tempfile
import threading
import time
import zipfile
import zlib
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

try:
    import fcntl
except ImportError:  # Windows: temp folders are then cleaned by age only
    fcntl = None  # type: ignore[assignment]

from brakedist.data import cache as _cache
from brakedist.data import formats as _formats
from brakedist.data.windows import window_count
from brakedist.errors import InputError, excerpt

SURFACES = ("asphalt", "concrete")
CHANNELS = _formats.CHANNELS
SESSION_HEADER = ("time_s", *CHANNELS)
ENTRY_COLUMNS = ("label_ft", "file", "valid_start", "valid_stop", "speed_mph")
ENTRY_OPTIONAL = ("surface",)
TRUTH_COLUMNS = ("file", "surface", "speed_mps", "mu", "true_distance_ft", "expected_distance_ft")
SESSIONS_DIR = "brake_data_csv"
#: Window lengths reported by the summary by default (the 1D and 2D models' inputs).
SUMMARY_LENGTHS = (6288, 10000)
CLOCK_RTOL, CLOCK_ATOL = _formats.CLOCK_RTOL, _formats.CLOCK_ATOL  # the clock check's
#: Sessions loaded at once (see _load).
_LOAD_WORKERS = max(1, min(4, os.cpu_count() or 1))

# ---- limits on hostile input ---------------------------------------------------------
# Sizes are checked before reading (a file's size, a zip member's declared size) and again
# while inflating, so a zip bomb costs one chunk of memory, not its inflated size.

#: Largest session CSV, in bytes (loose file, or zip member once inflated): about 5.8 M
#: rows of the writer's ~46 bytes, 3.9 min at 25 kHz (the paper's sessions are 8-15 s).
#: ``$BRAKEDIST_MAX_SESSION_MB`` raises or lowers it.
MAX_SESSION_BYTES = 256 << 20
#: Largest data_entry.csv or truth.csv, in bytes (~1 M sessions).
MAX_TABLE_BYTES = 64 << 20
#: Longest line of a session CSV, in bytes (a row of four numbers is ~46).
MAX_LINE_BYTES = 1024
#: Longest field of data_entry.csv or truth.csv (Python's csv module's own limit).
MAX_FIELD_CHARS = 131072
#: Largest label: no car needs 1,000 ft to stop from any road speed (a 1e30 ft label is a
#: unit or parsing error, and one such row drags a mean-squared fit to nonsense).
MAX_LABEL_FT = 1000.0
#: Zip members are inflated in chunks of this size.
_CHUNK = 1 << 20


def max_session_bytes() -> int:
    """The session-size cap: ``$BRAKEDIST_MAX_SESSION_MB`` (MiB) if set, else the default.

    Returns:
        The cap in bytes.

    Raises:
        InputError: the variable is not a positive number.
    """
    env = os.environ.get("BRAKEDIST_MAX_SESSION_MB")
    if not env:
        return MAX_SESSION_BYTES
    try:
        mb = float(env)
    except ValueError:
        mb = -1.0
    if not (mb > 0 and math.isfinite(mb)):
        raise InputError(f"BRAKEDIST_MAX_SESSION_MB must be a positive number, got {excerpt(env)}")
    return int(mb * (1 << 20))


def _too_big(size: int, cap: int, what: str) -> str:
    return f"{what} of {size:,} bytes is larger than the limit of {cap:,} bytes" + (
        " ($BRAKEDIST_MAX_SESSION_MB)" if what.startswith("session") else ""
    )


def _read_file_capped(path: Path, cap: int, display: str, what: str) -> bytes:
    """A file's bytes, refused before reading when it is larger than ``cap``."""
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size > cap:
                raise InputError(_too_big(size, cap, what), display)
            data = fh.read(cap + 1)  # a file that grew meanwhile is still cut at the cap
    except FileNotFoundError:
        raise InputError("file not found", display) from None
    except IsADirectoryError:
        raise InputError("is a folder, expected a CSV file", display) from None
    except OSError as err:
        raise InputError(f"cannot read ({err.strerror})", display) from None
    if len(data) > cap:
        raise InputError(_too_big(len(data), cap, what), display)
    return data


def _read_member_capped(
    zf: zipfile.ZipFile, info: zipfile.ZipInfo, cap: int, display: str, what: str
) -> bytearray:
    """A zip member's bytes, inflated chunk by chunk and never past ``cap``.

    The declared size is checked first (a bomb is refused without inflating anything);
    the running count guards against a member that inflates past what it declares.
    """
    if info.file_size > cap:
        raise InputError(_too_big(info.file_size, cap, what) + " once inflated", display)
    buf = bytearray()
    try:
        with zf.open(info) as fh:
            while chunk := fh.read(_CHUNK):
                buf += chunk
                if len(buf) > cap:
                    raise InputError(_too_big(len(buf), cap, what) + " once inflated", display)
    except (zipfile.BadZipFile, OSError, EOFError, zlib.error, RuntimeError) as err:
        # RuntimeError: an encrypted member; NotImplementedError: an unknown compression.
        raise InputError(f"cannot read from the zip ({excerpt(str(err), 100)})", display) from None
    except NotImplementedError as err:
        raise InputError(f"cannot read from the zip ({excerpt(str(err), 100)})", display) from None
    return buf


def _inside(path: Path, root_real: Path) -> bool:
    """Whether ``path``, with every link followed, lies inside ``root_real`` (resolved)."""
    try:
        return path.resolve().is_relative_to(root_real)
    except (OSError, RuntimeError):  # a link loop
        return False


Reporter = Callable[[InputError], None]


def _raise(err: InputError) -> None:
    raise err


def _umask() -> int:
    # mkstemp/mkdtemp create 0600/0700 entries; data sets should get the usual umask modes.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@dataclass(frozen=True)
class SessionEntry:
    """One row of ``data_entry.csv``.

    Attributes:
        label_ft: braking distance in ft (positive).
        file: session CSV name inside ``brake_data_csv/``.
        valid_start: first row of the constant-speed span (0-based).
        valid_stop: one past its last row.
        speed_mph: nominal target speed.
        surface: ``asphalt``, ``concrete`` or ``unknown``.
    """

    label_ft: float
    file: str
    valid_start: int
    valid_stop: int
    speed_mph: float
    surface: str


@dataclass(frozen=True)
class TruthRow:
    """One row of the simulator's ``truth.csv`` (hidden physical truth)."""

    file: str
    surface: str
    speed_mps: float
    mu: float
    true_distance_ft: float
    expected_distance_ft: float


def speed_class(speed_mph: float) -> str:
    """The nominal speed class of a session, as a string key (15.0 -> "15").

    Args:
        speed_mph: the nominal speed from data_entry.csv.

    Returns:
        The speed rounded to whole mph, as text.
    """
    return str(int(round(speed_mph)))


def _norm_surface(value: str) -> str:
    v = value.strip().lower()
    return v if v in SURFACES else "unknown"


# ---- small parsers ------------------------------------------------------------------


def _float(text: str, what: str, file: str, row: int) -> float:
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"{what} {excerpt(text.strip())} is not a number", file, row) from None
    if not math.isfinite(v):
        t = text.strip()  # float() took it: a number's spelling, short unless padded
        raise InputError(
            f"{what} is {t if len(t) <= 40 else excerpt(t)} (must be finite)", file, row
        )
    return v


def _int(text: str, what: str, file: str, row: int) -> int:
    try:
        return int(text)
    except ValueError:
        pass
    v = _float(text, what, file, row)
    if not v.is_integer():
        raise InputError(f"{what} {excerpt(text.strip())} is not a whole number", file, row)
    return int(v)


def _check_member_name(name: str, file: str, row: int | None = None) -> None:
    """Reject absolute paths and ``..`` (paths outside the data set / zip-slip)."""
    p = PurePosixPath(name.replace("\\", "/"))
    if (
        name.startswith(("/", "\\"))
        or (len(name) > 1 and name[1] == ":")
        or ".." in p.parts
        or "\\" in name
    ):
        raise InputError(f"path {excerpt(name)} points outside the data set", file, row)


def _decode_table(data: bytes | bytearray, display: str) -> str:
    """The text of a small CSV table (data_entry.csv, truth.csv), or one clear line."""
    if b"\x00" in data[:8192]:
        raise InputError("binary content, not a CSV text file", display)
    try:
        text = bytes(data).decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise InputError(f"not UTF-8 text ({err.reason} at byte {err.start})", display) from None
    if "\r" in text and "\n" not in text:
        raise InputError(
            "lines end in CR only (classic Mac OS): save the file with LF or CRLF line endings",
            display,
        )
    return text


def _read_text(path: Path, display: str) -> str:
    return _decode_table(_read_file_capped(path, MAX_TABLE_BYTES, display, "file"), display)


def _csv_rows(text: str, display: str) -> list[list[str]]:
    """All rows of a CSV table, or one line naming the line the csv module stopped at."""
    # newline="": the csv module sees every line ending itself (a CR inside a quoted field
    # stays data), as its documentation asks.
    reader = csv.reader(io.StringIO(text, newline=""))
    rows: list[list[str]] = []
    try:
        for r in reader:
            rows.append(r)
    except csv.Error as err:
        msg = str(err)
        if "field larger than field limit" in msg:
            msg = f"a field is longer than {MAX_FIELD_CHARS} characters (the limit)"
        raise InputError(f"line {reader.line_num}: not readable as CSV ({msg})", display) from None
    return rows


# ---- data_entry.csv -----------------------------------------------------------------


def _parse_data_entry(text: str, display: str, report: Reporter) -> list[tuple[int, SessionEntry]]:
    """Parse data_entry.csv text; report every bad row; return (row, entry) of good rows."""
    try:
        rows = _csv_rows(text, display)
    except InputError as err:
        report(err)
        return []
    # Blank lines are skipped but still counted, so row numbers match the file's lines.
    numbered = [(i, r) for i, r in enumerate(rows) if any(c.strip() for c in r)]
    if not numbered:
        report(InputError("empty file: no sessions", display))
        return []
    first = [c.strip().lower() for c in numbered[0][1]]
    known = set(ENTRY_COLUMNS) | set(ENTRY_OPTIONAL)
    offset = 0  # line index of data row 1 (blank lines count, so rows match the file)
    if any(c in known for c in first):
        cols = first
        missing = [c for c in ENTRY_COLUMNS if c not in cols]
        extra = [c for c in cols if c not in known]
        dup = [c for c, n in Counter(cols).items() if n > 1]
        if missing or extra or dup:
            parts = []
            if missing:
                parts.append("missing column(s) " + ", ".join(missing))
            if extra:
                parts.append(
                    "unexpected column(s) "
                    + ", ".join(excerpt(c, 30) for c in extra[:5])
                    + (f" and {len(extra) - 5} more" if len(extra) > 5 else "")
                )
            if dup:
                parts.append("repeated column(s) " + ", ".join(dup))
            report(InputError("header: " + "; ".join(parts), display))
            return []
        data = numbered[1:]
        offset = numbered[0][0] + 1
    else:
        # No header: the paper's order label, file, valid start, valid stop, speed[, surface].
        n = len(numbered[0][1])
        if n not in (5, 6):
            report(
                InputError(
                    f"no header and {n} columns; expected label_ft,file,valid_start,"
                    "valid_stop,speed_mph[,surface]",
                    display,
                    1,
                )
            )
            return []
        cols = list(ENTRY_COLUMNS) + (["surface"] if n == 6 else [])
        data = numbered
    entries: list[tuple[int, SessionEntry]] = []
    seen: dict[str, int] = {}
    for line_idx, cells in data:
        row = line_idx - offset + 1
        try:
            if len(cells) != len(cols):
                raise InputError(f"expected {len(cols)} columns, found {len(cells)}", display, row)
            rec = dict(zip(cols, cells, strict=True))
            label = _float(rec["label_ft"], "label_ft", display, row)
            if label <= 0:
                raise InputError(f"label_ft {label:g} is not positive", display, row)
            if label > MAX_LABEL_FT:
                raise InputError(
                    f"label_ft {label:g} is above {MAX_LABEL_FT:g} ft, farther than any car "
                    "needs to stop (a unit or parsing error?)",
                    display,
                    row,
                )
            name = rec["file"].strip()
            if not name:
                raise InputError("file name is empty", display, row)
            _check_member_name(name, display, row)
            start = _int(rec["valid_start"], "valid_start", display, row)
            stop = _int(rec["valid_stop"], "valid_stop", display, row)
            if start < 0 or stop < 0:
                raise InputError(
                    f"negative index (valid_start {start}, valid_stop {stop})", display, row
                )
            if stop <= start:
                raise InputError(
                    f"valid_stop {stop} is not after valid_start {start} (reversed or empty span)",
                    display,
                    row,
                )
            speed = _float(rec["speed_mph"], "speed_mph", display, row)
            if speed <= 0:
                raise InputError(f"speed_mph {speed:g} is not positive", display, row)
            if name in seen:
                raise InputError(
                    f"duplicate file {excerpt(name)} (first at row {seen[name]})", display, row
                )
            seen[name] = row
            surface = _norm_surface(rec.get("surface", ""))
            entries.append((row, SessionEntry(label, name, start, stop, speed, surface)))
        except InputError as err:
            report(err)
    if not data:
        report(InputError("no sessions (header only)", display))
    return entries


def read_data_entry(path: str | Path) -> list[SessionEntry]:
    """Read ``data_entry.csv``.

    Columns are found by header name (``label_ft,file,valid_start,valid_stop,speed_mph``
    and optionally ``surface``); a file without a header row is read in the paper's order.

    Args:
        path: the CSV file.

    Returns:
        One entry per session, in file order.

    Raises:
        InputError: on the first bad row or a bad header, naming the file and row.
    """
    path = Path(path)
    return [e for _, e in _parse_data_entry(_read_text(path, str(path)), str(path), _raise)]


def _parse_truth(text: str, display: str) -> dict[str, TruthRow]:
    rows = _csv_rows(text, display)
    if not rows:
        raise InputError("empty file", display)
    cols = [c.strip().lower() for c in rows[0]]
    if sorted(cols) != sorted(TRUTH_COLUMNS):
        raise InputError(
            f"header must be {','.join(TRUTH_COLUMNS)}, found {excerpt(','.join(cols))}", display
        )
    out: dict[str, TruthRow] = {}
    for row, cells in enumerate(rows[1:], start=1):
        if not any(c.strip() for c in cells):
            continue
        if len(cells) != len(cols):
            raise InputError(f"expected {len(cols)} columns, found {len(cells)}", display, row)
        rec = dict(zip(cols, cells, strict=True))
        name = rec["file"].strip()
        if name in out:
            raise InputError(f"duplicate file {excerpt(name)}", display, row)
        nums = {
            c: _float(rec[c], c, display, row)
            for c in ("speed_mps", "mu", "true_distance_ft", "expected_distance_ft")
        }
        out[name] = TruthRow(file=name, surface=_norm_surface(rec["surface"]), **nums)
    return out


def read_truth(path: str | Path) -> dict[str, TruthRow]:
    """Read the simulator's ``truth.csv``.

    Args:
        path: the CSV file.

    Returns:
        Rows keyed by session file name.
    """
    path = Path(path)
    return _parse_truth(_read_text(path, str(path)), str(path))


# ---- session CSVs -------------------------------------------------------------------

_SESSION_TYPES = {"time_s": pa.float64(), **{c: pa.float32() for c in CHANNELS}}
#: Session CSVs above this size are parsed on Arrow's thread pool (below it, one block or
#: two, threads gain nothing).
_THREADED_BYTES = 4 << 20


def _locate_bad_row(data: bytes | bytearray, display: str) -> InputError:
    """Find the first unparseable row the slow way (only on the error path).

    Lines are visited one at a time (never a list of millions of them), and a line longer
    than ``MAX_LINE_BYTES`` is reported by its length rather than parsed or quoted.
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
    if len(line) > MAX_LINE_BYTES:
        return InputError(
            f"line of {len(line):,} bytes is longer than the limit of {MAX_LINE_BYTES}", display, i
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
            binary file, CR-only line endings, a line over ``MAX_LINE_BYTES`` and a file
            over :func:`max_session_bytes`.
    """
    if isinstance(source, bytes | bytearray):
        data = source
    elif isinstance(source, memoryview):
        data = bytes(source)
    else:
        data = _read_file_capped(Path(source), max_session_bytes(), name, "session CSV")
    if len(data) <= 65536 and not bytes(data).strip():
        raise InputError("empty file", name)
    if _is_binary(data[:4096]):
        raise InputError("binary content, not a CSV text file (time_s,ax_g,ay_g,az_g)", name)
    nl = data.find(b"\n", 0, MAX_LINE_BYTES + 2)
    if nl < 0:
        if len(data) > MAX_LINE_BYTES + 1:
            if b"\r" in data[: MAX_LINE_BYTES + 2]:
                raise InputError(
                    "lines end in CR only (classic Mac OS): save the file with LF or CRLF "
                    "line endings",
                    name,
                )
            raise InputError(
                f"first line is longer than the limit of {MAX_LINE_BYTES} bytes "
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
    # Small files are parsed on this thread: Arrow's thread pool is then never started,
    # so no worker thread can still be running while the interpreter exits after an error
    # (an abort, exit 134, about one run in ten otherwise). Big files keep the pool.
    threads = len(data) > _THREADED_BYTES
    try:
        table = pacsv.read_csv(
            pa.py_buffer(data),
            read_options=pacsv.ReadOptions(
                skip_rows=1, column_names=list(SESSION_HEADER), use_threads=threads
            ),
            parse_options=pacsv.ParseOptions(ignore_empty_lines=False),
            convert_options=pacsv.ConvertOptions(column_types=_SESSION_TYPES, null_values=[]),
        )
    except pa.ArrowInvalid:
        raise _locate_bad_row(data, name) from None
    n = table.num_rows
    if n < 2:
        raise InputError(f"{n} data row(s): need at least 2 to read the sample rate", name)
    t = table.column(0).to_numpy()
    sig = np.empty((n, 3), dtype=np.float32)
    for j in range(3):
        # Chunk by chunk, zero-copy views of Arrow's buffers: one copy into (n, 3), not two.
        a = 0
        for chunk in table.column(j + 1).chunks:
            m = len(chunk)
            sig[a : a + m, j] = chunk.to_numpy(zero_copy_only=True)
            a += m
    del table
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
    return sig, _formats.rate_from_clock(t, name)


def read_session(source: str | Path | bytes, name: str) -> tuple[np.ndarray, float]:
    """One session file by its name's suffix: a recording (``.mf4``, ``.mdf``, ``.tdms``,
    ``.wav``; see :mod:`brakedist.data.formats`) or the contract's CSV.

    Args:
        source: a path, or the file's bytes.
        name: the file's name (its suffix picks the reader), used in errors.

    Returns:
        ``(signal, fs)`` as :func:`read_session_csv`.
    """
    if not _formats.is_recording(name):
        return read_session_csv(source, name)
    if not isinstance(source, bytes | bytearray | memoryview):
        source = _read_file_capped(Path(source), max_session_bytes(), name, "session file")
    return _formats.read_recording(bytes(source), name)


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
    """Write one session CSV atomically (temp file in the same folder, then rename).

    Args:
        path: the target file.
        signal_g: (n, 3) acceleration in g (stored as float32).
        fs: sample rate in Hz; ``time_s`` is ``round(arange(n) / fs, 9)``.
    """
    path = Path(path)
    table = _session_table(signal_g, fs)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        pacsv.write_csv(table, tmp, write_options=_WRITE_OPTIONS)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _entry_csv_text(entries: Sequence[SessionEntry]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*ENTRY_COLUMNS, "surface"])
    for e in entries:
        w.writerow(
            [f"{e.label_ft:g}", e.file, e.valid_start, e.valid_stop, f"{e.speed_mph:g}", e.surface]
        )
    return buf.getvalue()


def _truth_csv_text(truth: Sequence[TruthRow]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TRUTH_COLUMNS)
    for r in truth:
        w.writerow([r.file, r.surface] + [repr(float(getattr(r, c))) for c in TRUTH_COLUMNS[2:]])
    return buf.getvalue()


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

    Returns:
        The data set folder.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError("exists and is not a folder", out_dir)
    if out_dir.is_dir() and any(out_dir.iterdir()) and not force:
        raise InputError("exists and is not empty (pass force to replace it)", out_dir)
    try:
        return _write_dataset(out_dir, entries, signals, fs, truth, zip)
    except OSError as err:  # a read-only folder, a full disk: one line, not a traceback
        raise InputError(
            f"cannot write the data set here ({err.strerror or type(err).__name__})", out_dir
        ) from None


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


def _write_dataset(
    out_dir: Path,
    entries: list[SessionEntry],
    signals: Iterable[tuple[str, np.ndarray]] | Callable[[str], np.ndarray],
    fs: float,
    truth: list[TruthRow] | None,
    zip: bool,
) -> Path:
    """write_dataset's body: build in a locked hidden sibling, then rename into place."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    _clean_abandoned(out_dir)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}{_TMP_TAG}", dir=out_dir.parent))
    held = None
    try:
        # Held until the rename: the next writer's clean-up knows this folder is alive.
        held = _lock_dir(tmp)
        os.chmod(tmp, 0o777 & ~_umask())
        (tmp / "data_entry.csv").write_text(_entry_csv_text(entries))
        if truth is not None:
            (tmp / "truth.csv").write_text(_truth_csv_text(truth))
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
                    zf.writestr(f"{SESSIONS_DIR}/{e.file}", session_csv_bytes(arr, fs))
                else:
                    dest = tmp / SESSIONS_DIR / e.file
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    write_session_csv(dest, arr, fs)
                del arr  # let the producer's array go before the next one is made
        finally:
            if zf is not None:
                zf.close()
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
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        _unlock(held)
    return out_dir


# ---- loading ------------------------------------------------------------------------


class Dataset:
    """A loaded data set: entries plus memory-mapped sessions from the cache.

    Attributes:
        root: the data set folder or zip.
        entries: one per session, in data_entry order (session id = index).
        sample_rate: the common sample rate in Hz.
        truth: truth.csv rows by file, or None.
    """

    def __init__(
        self,
        root: Path,
        entries: list[SessionEntry],
        sample_rate: float,
        signals: list[np.ndarray],
        truth: dict[str, TruthRow] | None = None,
    ):
        self.root = root
        self.entries = entries
        self.sample_rate = sample_rate
        self.truth = truth
        self._signals = signals

    def __repr__(self) -> str:
        return f"Dataset({str(self.root)!r}, {self.n_sessions} sessions, {self.sample_rate:g} Hz)"

    @property
    def n_sessions(self) -> int:
        """Number of sessions."""
        return len(self.entries)

    @property
    def labels(self) -> np.ndarray:
        """Braking distances in ft, float64 (n_sessions,)."""
        return np.array([e.label_ft for e in self.entries], dtype=np.float64)

    @property
    def surfaces(self) -> np.ndarray:
        """Surface of each session (str array)."""
        return np.array([e.surface for e in self.entries], dtype=str)

    @property
    def speeds_mph(self) -> np.ndarray:
        """Nominal speed of each session in mph (float64)."""
        return np.array([e.speed_mph for e in self.entries], dtype=np.float64)

    @property
    def files(self) -> list[str]:
        """Session CSV names."""
        return [e.file for e in self.entries]

    def signal(self, i: int) -> np.ndarray:
        """Whole session ``i``, (n, 3) float32 in g, memory-mapped read-only.

        Args:
            i: session id.

        Returns:
            The array.
        """
        return self._signals[i]

    def valid(self, i: int) -> np.ndarray:
        """The constant-speed span ``[valid_start, valid_stop)`` of session ``i``.

        Args:
            i: session id.

        Returns:
            A view (valid_stop - valid_start, 3).
        """
        e = self.entries[i]
        return self._signals[i][e.valid_start : e.valid_stop]

    def summary(self, lengths: Sequence[int] = SUMMARY_LENGTHS) -> dict:
        """Counts and ranges for reports and ``brakedist validate`` (JSON-ready).

        Args:
            lengths: window lengths whose window counts to report.

        Returns:
            A dict of plain numbers, strings, lists and dicts.
        """

        def stats(x: np.ndarray) -> dict[str, float]:
            x = np.asarray(x, dtype=np.float64)
            return {
                "min": float(x.min()),
                "mean": float(x.mean()),
                "max": float(x.max()),
                "std": float(x.std()),
            }

        fs = self.sample_rate
        dur = np.array([s.shape[0] for s in self._signals]) / fs
        span = np.array([e.valid_stop - e.valid_start for e in self.entries])
        labels = self.labels
        classes = [speed_class(e.speed_mph) for e in self.entries]
        order = sorted(set(classes), key=float)
        return {
            "root": str(self.root),
            "n_sessions": self.n_sessions,
            "sample_rate_hz": fs,
            "sessions_per_surface": dict(sorted(Counter(self.surfaces.tolist()).items())),
            "sessions_per_speed_mph": {c: classes.count(c) for c in order},
            "sessions_per_surface_speed": {
                f"{s}/{c}": n
                for (s, c), n in sorted(
                    Counter(zip(self.surfaces.tolist(), classes, strict=True)).items()
                )
            },
            "duration_s": {k: v for k, v in stats(dur).items() if k != "std"},
            "valid_span_s": {k: v for k, v in stats(span / fs).items() if k != "std"},
            "label_ft": stats(labels),
            "label_ft_per_speed_mph": {c: stats(labels[[k == c for k in classes]]) for c in order},
            "windows_per_length": {
                str(L): int(sum(window_count(int(n), int(L)) for n in span)) for L in lengths
            },
            "has_truth": self.truth is not None,
        }


def _open_zip(path: Path) -> zipfile.ZipFile:
    """Open a zip, or one clear line for a damaged one."""
    try:
        return zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:
        raise InputError(f"not a readable zip ({excerpt(str(err), 100)})", path) from None


class _Source:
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
        self.zip = _open_zip(zpath)
        self.zip_path = zpath
        self.zip_stat = zpath.stat()
        for info in self.zip.infolist():
            _check_member_name(info.filename, str(zpath))
        for info in self.zip.infolist():
            if info.is_dir():
                continue
            for p in prefixes:
                if info.filename.startswith(p):
                    self.members.setdefault(info.filename[len(p) :], info)

    def close(self) -> None:
        if self.zip is not None:
            self.zip.close()


def _find_zip_prefix(zf: zipfile.ZipFile, zpath: Path) -> str:
    """The folder inside a data-set zip that holds data_entry.csv ('' or 'NAME/')."""
    cands = [n for n in zf.namelist() if PurePosixPath(n).name == "data_entry.csv"]
    if not cands:
        raise InputError("no data_entry.csv inside the zip", zpath)
    best = min(cands, key=lambda n: n.count("/"))
    return best[: -len("data_entry.csv")]


def _load_session(
    src: _Source, e: SessionEntry, store: _cache.SessionCache, entry_display: str, row: int
) -> tuple[np.ndarray, float]:
    """One session from the cache, or parsed (and cached) on a miss."""
    cap = max_session_bytes()
    if src.folder is not None:
        link = src.folder / e.file
        display = str(link)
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
        if st.st_size > cap:
            raise InputError(_too_big(st.st_size, cap, "session CSV"), display)
        key = store.lookup_stat(path, st)
        if key is not None:
            hit = store.get(key)
            if hit is not None:
                return hit
        data = _read_file_capped(path, cap, display, "session CSV")
        key = _cache.key_for_bytes(data)
        hit = store.get(key)
        if hit is None:
            arr, fs = read_session(data, display)
            del data
            hit = store.put(key, arr, fs), fs
        store.remember_stat(path, st, key)
        return hit
    assert src.zip is not None and src.zip_path is not None and src.zip_stat is not None
    info = src.members.get(e.file)
    if info is None:
        raise InputError(f"{excerpt(e.file)} is missing from {src.zip_path}", entry_display, row)
    display = f"{src.zip_path}:{info.filename}"
    if info.file_size > cap:  # before the cache: a bomb costs nothing, not even a lookup
        raise InputError(_too_big(info.file_size, cap, "session CSV") + " once inflated", display)
    key = _cache.key_for_zip_member(src.zip_path, src.zip_stat, info)
    hit = store.get(key)
    if hit is not None:
        return hit
    with src.lock:  # one reader at a time on the shared zip file handle
        data = _read_member_capped(src.zip, info, cap, display, "session CSV")
    arr, fs = read_session(data, display)
    del data
    return store.put(key, arr, fs), fs


def _load(
    path: str | Path,
    cache_dir: str | Path | None,
    progress: bool,
    min_window: int | None,
    report: Reporter,
) -> Dataset | None:
    """Load and check a data set, sending each problem to ``report`` (which may raise)."""
    root = Path(path)
    n_problems = 0

    def rep(err: InputError) -> None:
        nonlocal n_problems
        n_problems += 1
        report(err)

    try:
        root_real = root.resolve()
    except (OSError, RuntimeError):
        root_real = root.absolute()
    src = _Source(str(root), root_real)
    truth_text: tuple[str, str] | None = None

    def inside(p: Path) -> Path:
        # data_entry.csv, truth.csv and the sessions' folder or zip obey the sessions' rule.
        if p.exists() and not _inside(p, root_real):
            raise InputError("is a link that leads outside the data set; refused", p)
        return p

    try:
        if root.is_dir():
            entry_path = inside(root / "data_entry.csv")
            entry_display = str(entry_path)
            entry_text = _read_text(entry_path, entry_display)
            if inside(root / SESSIONS_DIR).is_dir():
                src.folder = root / SESSIONS_DIR
            elif inside(root / f"{SESSIONS_DIR}.zip").is_file():
                src.open_zip(root / f"{SESSIONS_DIR}.zip", ("", f"{SESSIONS_DIR}/"))
            else:
                raise InputError(f"neither {SESSIONS_DIR}/ nor {SESSIONS_DIR}.zip found", root)
            if inside(root / "truth.csv").is_file():
                truth_text = (
                    _read_text(root / "truth.csv", str(root / "truth.csv")),
                    str(root / "truth.csv"),
                )
        elif root.is_file() and zipfile.is_zipfile(root):
            with _open_zip(root) as zf:
                for info in zf.infolist():
                    _check_member_name(info.filename, str(root))
                prefix = _find_zip_prefix(zf, root)
                entry_display = f"{root}:{prefix}data_entry.csv"
                names = set(zf.namelist())
                entry_text = _decode_table(
                    _read_member_capped(
                        zf,
                        zf.getinfo(f"{prefix}data_entry.csv"),
                        MAX_TABLE_BYTES,
                        entry_display,
                        "file",
                    ),
                    entry_display,
                )
                if f"{prefix}truth.csv" in names:
                    truth_display = f"{root}:{prefix}truth.csv"
                    truth_text = (
                        _decode_table(
                            _read_member_capped(
                                zf,
                                zf.getinfo(f"{prefix}truth.csv"),
                                MAX_TABLE_BYTES,
                                truth_display,
                                "file",
                            ),
                            truth_display,
                        ),
                        truth_display,
                    )
            src.open_zip(root, (f"{prefix}{SESSIONS_DIR}/",))
        elif root.exists():
            raise InputError("not a data set folder or zip", root)
        else:
            raise InputError("no such data set folder or zip", root)
    except InputError as err:
        src.close()
        rep(err)
        return None

    try:
        numbered = _parse_data_entry(entry_text, entry_display, rep)
        entries = [e for _, e in numbered]
        rows = [r for r, _ in numbered]
        truth = None
        if truth_text is not None:
            try:
                truth = _parse_truth(*truth_text)
                missing = [e.file for e in entries if e.file not in truth]
                if missing:
                    raise InputError(
                        f"no row for {len(missing)} session(s), first {excerpt(missing[0])}",
                        truth_text[1],
                    )
            except InputError as err:
                rep(err)
        store = _cache.SessionCache(cache_dir)
        signals: list[np.ndarray] = []
        fs0: float | None = None
        fs0_file = ""
        bar = _progress_bar(progress, len(entries))
        # Sessions load on a small thread pool: hashing, numpy checks and the cache write
        # are serial stretches that leave cores idle between pyarrow's parallel parses
        # (all of them release the GIL). Results are consumed in entry order, so errors
        # come out in the same order as with a plain loop.
        pool = ThreadPoolExecutor(max_workers=_LOAD_WORKERS)
        futures = [
            pool.submit(_load_session, src, e, store, entry_display, row)
            for e, row in zip(entries, rows, strict=True)
        ]
        try:
            for e, row, fut in zip(entries, rows, futures, strict=True):
                try:
                    arr, fs = fut.result()
                    if fs0 is None:
                        fs0, fs0_file = fs, e.file
                    elif abs(fs - fs0) > 1e-6 * fs0:
                        raise InputError(
                            f"sample rate {fs:g} Hz differs from {fs0:g} Hz of {fs0_file}",
                            _display_of(src, e),
                        )
                    n = arr.shape[0]
                    if e.valid_stop > n:
                        raise InputError(
                            f"valid_stop {e.valid_stop} is beyond the {n} rows of {e.file}",
                            entry_display,
                            row,
                        )
                    if min_window is not None and e.valid_stop - e.valid_start < min_window:
                        raise InputError(
                            f"valid span of {e.valid_stop - e.valid_start} rows is shorter than "
                            f"one window of {min_window}",
                            entry_display,
                            row,
                        )
                    signals.append(arr)
                except InputError as err:
                    rep(err)
                if bar is not None:
                    bar[0].advance(bar[1])
        finally:
            for fut in futures:
                fut.cancel()  # after a raised error, nothing more is started
            pool.shutdown(wait=True)
            if bar is not None:
                bar[0].stop()
            store.flush()
    finally:
        src.close()
    if n_problems or fs0 is None:
        return None
    return Dataset(root, entries, fs0, signals, truth)


def _display_of(src: _Source, e: SessionEntry) -> str:
    if src.folder is not None:
        return str(src.folder / e.file)
    info = src.members.get(e.file)
    return f"{src.zip_path}:{info.filename if info else e.file}"


def _progress_bar(enabled: bool, total: int):
    if not enabled:
        return None
    from rich.console import Console
    from rich.progress import Progress

    console = Console(stderr=True)
    if not console.is_terminal:
        return None  # a bar in a log or a pipe is noise
    prog = Progress(console=console, transient=True)
    prog.start()
    return prog, prog.add_task("loading sessions", total=total)


def load_dataset(
    path: str | Path,
    *,
    cache_dir: str | Path | None = None,
    progress: bool = False,
    min_window: int | None = None,
) -> Dataset:
    """Load a data set, checking everything in the data contract.

    Args:
        path: a data set folder (with brake_data_csv/ or brake_data_csv.zip), or a zip
            holding data_entry.csv and brake_data_csv/.
        cache_dir: the session cache folder; None means ``$BRAKEDIST_CACHE`` or
            ``~/.cache/brakedist``.
        progress: show a progress bar over sessions (on stderr).
        min_window: if given, every valid span must hold at least this many rows.

    Returns:
        The data set, sessions memory-mapped from the cache.

    Raises:
        InputError: on the first problem, naming the file and row.
    """
    ds = _load(path, cache_dir, progress, min_window, _raise)
    if ds is None:  # only when nothing raised yet nothing loaded
        raise InputError("no sessions", path)
    return ds
