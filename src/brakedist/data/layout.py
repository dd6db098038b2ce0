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
"""

from __future__ import annotations

import csv
import io
import math
import os
import shutil
import tempfile
import threading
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

from brakedist.data import cache as _cache
from brakedist.data.windows import window_count
from brakedist.errors import InputError

SURFACES = ("asphalt", "concrete")
CHANNELS = ("ax_g", "ay_g", "az_g")
SESSION_HEADER = ("time_s", *CHANNELS)
ENTRY_COLUMNS = ("label_ft", "file", "valid_start", "valid_stop", "speed_mph")
ENTRY_OPTIONAL = ("surface",)
TRUTH_COLUMNS = ("file", "surface", "speed_mps", "mu", "true_distance_ft", "expected_distance_ft")
SESSIONS_DIR = "brake_data_csv"
#: Window lengths reported by the summary by default (the 1D and 2D models' inputs).
SUMMARY_LENGTHS = (6288, 10000)
#: Relative tolerance of the clock check, on top of the 9-decimal rounding of time_s.
CLOCK_RTOL = 1e-3
CLOCK_ATOL = 2e-9
#: Sessions loaded at once (see _load).
_LOAD_WORKERS = max(1, min(4, os.cpu_count() or 1))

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
        raise InputError(f"{what} {text.strip()!r} is not a number", file, row) from None
    if not math.isfinite(v):
        raise InputError(f"{what} is {text.strip()} (must be finite)", file, row)
    return v


def _int(text: str, what: str, file: str, row: int) -> int:
    try:
        return int(text)
    except ValueError:
        pass
    v = _float(text, what, file, row)
    if not v.is_integer():
        raise InputError(f"{what} {text.strip()!r} is not a whole number", file, row)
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
        raise InputError(f"path {name!r} points outside the data set", file, row)


def _read_text(path: Path, display: str) -> str:
    try:
        return path.read_bytes().decode("utf-8-sig")
    except FileNotFoundError:
        raise InputError("file not found", display) from None
    except IsADirectoryError:
        raise InputError("is a folder, expected a CSV file", display) from None
    except UnicodeDecodeError as err:
        raise InputError(f"not UTF-8 text ({err.reason})", display) from None
    except OSError as err:
        raise InputError(f"cannot read ({err.strerror})", display) from None


# ---- data_entry.csv -----------------------------------------------------------------


def _parse_data_entry(text: str, display: str, report: Reporter) -> list[tuple[int, SessionEntry]]:
    """Parse data_entry.csv text; report every bad row; return (row, entry) of good rows."""
    rows = [r for r in csv.reader(io.StringIO(text))]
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
                parts.append("unexpected column(s) " + ", ".join(repr(c) for c in extra))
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
                    f"duplicate file {name!r} (first at row {seen[name]})", display, row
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
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if header is None:
        raise InputError("empty file", display)
    cols = [c.strip().lower() for c in header]
    if sorted(cols) != sorted(TRUTH_COLUMNS):
        raise InputError(
            f"header must be {','.join(TRUTH_COLUMNS)}, found {','.join(cols)}", display
        )
    out: dict[str, TruthRow] = {}
    for row, cells in enumerate(reader, start=1):
        if not any(c.strip() for c in cells):
            continue
        if len(cells) != len(cols):
            raise InputError(f"expected {len(cols)} columns, found {len(cells)}", display, row)
        rec = dict(zip(cols, cells, strict=True))
        name = rec["file"].strip()
        if name in out:
            raise InputError(f"duplicate file {name!r}", display, row)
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


def _locate_bad_row(data: bytes, display: str) -> InputError:
    """Find the first unparseable row the slow way (only on the error path)."""
    lines = data.split(b"\n")
    last = len(lines) - 1
    if lines[last] == b"":
        last -= 1  # the final newline ends the last row; it does not start one
    for i in range(1, last + 1):
        line = lines[i].rstrip(b"\r")
        fields = line.split(b",")
        if len(fields) != len(SESSION_HEADER):
            if i == last and not data.endswith(b"\n"):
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
                txt = f.decode(errors="replace").strip()
                return InputError(f"{name} {txt!r} is not a number", display, i)
    return InputError("cannot parse as CSV", display)


def read_session_csv(source: str | Path | bytes, name: str) -> tuple[np.ndarray, float]:
    """Parse one session CSV (header ``time_s,ax_g,ay_g,az_g``).

    Args:
        source: a path, or the file's bytes.
        name: how to name the file in errors.

    Returns:
        (signal, fs): C-contiguous float32 array (n, 3) in g, and the sample rate in Hz
        estimated over the whole clock, (n - 1) / (t_last - t_first), snapped to a whole
        number of Hz when within 1 ppm of one.

    Raises:
        InputError: bad header, text/NaN/inf in numbers, empty or truncated file,
            fewer than 2 rows, non-monotonic or non-uniform clock; naming the row.
    """
    if isinstance(source, bytes | bytearray | memoryview):
        data = bytes(source)
    else:
        try:
            data = Path(source).read_bytes()
        except FileNotFoundError:
            raise InputError("file not found", name) from None
        except OSError as err:
            raise InputError(f"cannot read ({err.strerror})", name) from None
    if not data.strip():
        raise InputError("empty file", name)
    nl = data.find(b"\n")
    head = (data if nl < 0 else data[:nl]).decode("utf-8-sig", errors="replace")
    cols = tuple(c.strip().strip('"') for c in head.strip().split(","))
    if cols != SESSION_HEADER:
        raise InputError(f"header must be {','.join(SESSION_HEADER)}, found {head.strip()!r}", name)
    try:
        table = pacsv.read_csv(
            pa.py_buffer(data),
            read_options=pacsv.ReadOptions(skip_rows=1, column_names=list(SESSION_HEADER)),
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
    d = np.diff(t)
    if not (d > 0).all():
        j = int(np.argmin(d > 0))
        raise InputError(f"clock not increasing: time_s {t[j + 1]!r} after {t[j]!r}", name, j + 2)
    # The median of ~4k evenly spaced steps is as robust as the full median, 10x cheaper.
    dt = float(np.median(d[:: max(1, d.size // 4096)]))
    bad = np.abs(d - dt) > CLOCK_RTOL * dt + CLOCK_ATOL
    if bad.any():
        j = int(np.argmax(bad))
        raise InputError(
            f"non-uniform clock: step {d[j]:.9g} s from the previous row, expected {dt:.9g} s",
            name,
            j + 2,
        )
    fs_est = (n - 1) / (t[-1] - t[0])
    fs = float(round(fs_est))
    if abs(fs_est - fs) > 1e-6 * fs_est:
        fs = float(f"{fs_est:.9g}")
    return sig, fs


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
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))
    try:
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
            old = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.old-", dir=out_dir.parent))
            os.replace(out_dir, old / "d")
            os.replace(tmp, out_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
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
    except (zipfile.BadZipFile, OSError) as err:
        raise InputError(f"not a readable zip ({err})", path) from None


class _Source:
    """Where the session CSVs live: a folder, or a zip (standalone or inside the folder)."""

    def __init__(self, display_root: str):
        self.display_root = display_root
        self.folder: Path | None = None
        self.zip: zipfile.ZipFile | None = None
        self.zip_path: Path | None = None
        self.zip_stat: os.stat_result | None = None
        self.members: dict[str, zipfile.ZipInfo] = {}
        self.lock = threading.Lock()

    def open_zip(self, zpath: Path, prefixes: Sequence[str]) -> None:
        try:
            self.zip = zipfile.ZipFile(zpath)
        except (zipfile.BadZipFile, OSError) as err:
            raise InputError(f"not a readable zip ({err})", zpath) from None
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
    if src.folder is not None:
        path = (src.folder / e.file).resolve()
        display = str(src.folder / e.file)
        try:
            st = path.stat()
        except FileNotFoundError:
            raise InputError(
                f"{e.file!r} is missing from {src.folder}", entry_display, row
            ) from None
        if not path.is_file():
            raise InputError(f"{e.file!r} is not a file", entry_display, row)
        key = store.lookup_stat(path, st)
        if key is not None:
            hit = store.get(key)
            if hit is not None:
                return hit
        try:
            data = path.read_bytes()
        except OSError as err:
            raise InputError(f"cannot read ({err.strerror})", display) from None
        key = _cache.key_for_bytes(data)
        hit = store.get(key)
        if hit is None:
            arr, fs = read_session_csv(data, display)
            del data
            hit = store.put(key, arr, fs), fs
        store.remember_stat(path, st, key)
        return hit
    assert src.zip is not None and src.zip_path is not None and src.zip_stat is not None
    info = src.members.get(e.file)
    if info is None:
        raise InputError(f"{e.file!r} is missing from {src.zip_path}", entry_display, row)
    display = f"{src.zip_path}:{info.filename}"
    key = _cache.key_for_zip_member(src.zip_path, src.zip_stat, info)
    hit = store.get(key)
    if hit is not None:
        return hit
    try:
        with src.lock:  # one reader at a time on the shared zip file handle
            data = src.zip.read(info)
    except (zipfile.BadZipFile, OSError, EOFError, zlib.error) as err:
        raise InputError(f"cannot read from the zip ({err})", display) from None
    arr, fs = read_session_csv(data, display)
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

    src = _Source(str(root))
    truth_text: tuple[str, str] | None = None
    try:
        if root.is_dir():
            entry_path = root / "data_entry.csv"
            entry_display = str(entry_path)
            entry_text = _read_text(entry_path, entry_display)
            if (root / SESSIONS_DIR).is_dir():
                src.folder = root / SESSIONS_DIR
            elif (root / f"{SESSIONS_DIR}.zip").is_file():
                src.open_zip(root / f"{SESSIONS_DIR}.zip", ("", f"{SESSIONS_DIR}/"))
            else:
                raise InputError(f"neither {SESSIONS_DIR}/ nor {SESSIONS_DIR}.zip found", root)
            if (root / "truth.csv").is_file():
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
                try:
                    entry_text = zf.read(f"{prefix}data_entry.csv").decode("utf-8-sig")
                    if f"{prefix}truth.csv" in zf.namelist():
                        truth_text = (
                            zf.read(f"{prefix}truth.csv").decode("utf-8-sig"),
                            f"{root}:{prefix}truth.csv",
                        )
                except UnicodeDecodeError as err:
                    raise InputError(f"not UTF-8 text ({err.reason})", entry_display) from None
                except (zipfile.BadZipFile, OSError, EOFError, zlib.error) as err:
                    raise InputError(f"damaged zip member ({err})", entry_display) from None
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
                        f"no row for {len(missing)} session(s), first {missing[0]!r}", truth_text[1]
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
