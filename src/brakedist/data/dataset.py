"""A loaded data set (:class:`Dataset`) and :func:`load_dataset`, which checks the contract.

Sessions are parsed once into the content-keyed cache and memory-mapped from it; a load
either returns a whole, consistent data set or raises (or reports) every problem.
"""

from __future__ import annotations

import zipfile
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from brakedist.data import cache
from brakedist.data.index_files import decode_table, parse_data_entry, parse_truth, read_table_text
from brakedist.data.layout import (
    MAX_TABLE_BYTES,
    SESSIONS_DIR,
    SUMMARY_LENGTHS,
    Reporter,
    SessionEntry,
    TruthRow,
    check_member_name,
    inside_root,
    raise_error,
    read_member_capped,
    speed_class,
    window_count,
)
from brakedist.data.session import (
    SessionSource,
    display_of,
    find_zip_prefix,
    load_session,
    open_zip,
)
from brakedist.errors import InputError, excerpt
from brakedist.pool import default_workers

#: Sessions loaded at once (see load_checked).
_LOAD_WORKERS = default_workers()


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
        self._digest: str | None = None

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
    def measured_speeds_mph(self) -> np.ndarray:
        """Measured speed of each session in mph (a recording's speed channel), float64;
        NaN where data_entry.csv holds none."""
        m = [e.measured_speed_mph for e in self.entries]
        return np.array([np.nan if v is None else v for v in m], dtype=np.float64)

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

    def digest(self) -> str:
        """A content digest of the loaded samples, entries and rate (computed once): another
        for a re-simulated or edited set at the same path (``reproduce --resume``)."""
        if self._digest is None:
            self._digest = cache.digest_of(self.sample_rate, self.entries, self._signals)
        return self._digest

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


class _Problems:
    """Passes each problem on to the caller's reporter, counting them."""

    def __init__(self, report: Reporter) -> None:
        self.report = report
        self.n = 0

    def __call__(self, err: InputError) -> None:
        self.n += 1
        self.report(err)


@dataclass(frozen=True)
class _Tables:
    """A data set's tables as text: data_entry.csv, and truth.csv where there is one."""

    entry_text: str
    entry_display: str
    truth: tuple[str, str] | None  # (text, display)


class _FolderTables:
    """Tables and sessions of a data set folder."""

    def __init__(self, root: Path, root_real: Path) -> None:
        self.root, self.root_real = root, root_real

    def _inside(self, p: Path) -> Path:
        # data_entry.csv, truth.csv and the sessions' folder or zip obey the sessions' rule.
        if p.exists() and not inside_root(p, self.root_real):
            raise InputError("is a link that leads outside the data set; refused", p)
        return p

    def read(self, name: str, required: bool) -> tuple[str, str] | None:
        path = self._inside(self.root / name)
        if not required and not path.is_file():
            return None
        return read_table_text(path, str(path)), str(path)

    def attach_sessions(self, src: SessionSource) -> None:
        if self._inside(self.root / SESSIONS_DIR).is_dir():
            src.folder = self.root / SESSIONS_DIR
        elif self._inside(self.root / f"{SESSIONS_DIR}.zip").is_file():
            src.open_zip(self.root / f"{SESSIONS_DIR}.zip", ("", f"{SESSIONS_DIR}/"))
        else:
            raise InputError(f"neither {SESSIONS_DIR}/ nor {SESSIONS_DIR}.zip found", self.root)


class _ZipTables:
    """Tables and sessions of a data set zip (members checked, the common prefix found)."""

    def __init__(self, root: Path, zf: zipfile.ZipFile) -> None:
        for info in zf.infolist():
            check_member_name(info.filename, str(root))
        self.root, self.zf = root, zf
        self.prefix = find_zip_prefix(zf, root)
        self.names = set(zf.namelist())

    def read(self, name: str, required: bool) -> tuple[str, str] | None:
        member = f"{self.prefix}{name}"
        if not required and member not in self.names:
            return None
        display = f"{self.root}:{member}"
        raw = read_member_capped(self.zf, self.zf.getinfo(member), MAX_TABLE_BYTES, display, "file")
        return decode_table(raw, display), display

    def attach_sessions(self, src: SessionSource) -> None:
        src.open_zip(self.root, (f"{self.prefix}{SESSIONS_DIR}/",))


def _read_tables(reader: _FolderTables | _ZipTables, src: SessionSource) -> _Tables:
    """data_entry.csv, then the sessions' folder or zip, then truth.csv if present."""
    entry_text, entry_display = reader.read("data_entry.csv", required=True)
    reader.attach_sessions(src)
    return _Tables(entry_text, entry_display, reader.read("truth.csv", required=False))


def find_tables(root: Path, root_real: Path, src: SessionSource) -> _Tables:
    """A data set's tables, with ``src`` pointed at its sessions: one path for a folder and
    a zip.

    Raises:
        InputError: not a data set, a table missing or unreadable, a link out of it.
    """
    if root.is_dir():
        return _read_tables(_FolderTables(root, root_real), src)
    if root.is_file() and zipfile.is_zipfile(root):
        with open_zip(root) as zf:
            return _read_tables(_ZipTables(root, zf), src)
    if root.exists():
        raise InputError("not a data set folder or zip", root)
    raise InputError("no such data set folder or zip", root)


def _truth_for(tables: _Tables, entries: list[SessionEntry], rep: _Problems):
    """truth.csv's rows (None without one, or where it is unreadable or lacks a session)."""
    if tables.truth is None:
        return None
    try:
        truth = parse_truth(*tables.truth)
        missing = [e.file for e in entries if e.file not in truth]
        if missing:
            raise InputError(
                f"no row for {len(missing)} session(s), first {excerpt(missing[0])}",
                tables.truth[1],
            )
    except InputError as err:
        rep(err)
        return None
    return truth


@dataclass
class _Rate:
    """The data set's one sample rate: the first session's, which every other must match."""

    fs: float | None = None
    file: str = ""

    def check(self, fs: float, file: str, display: str) -> None:
        if self.fs is None:
            self.fs, self.file = fs, file
        elif abs(fs - self.fs) > 1e-6 * self.fs:
            raise InputError(
                f"sample rate {fs:g} Hz differs from {self.fs:g} Hz of {self.file}", display
            )


def _check_span(e: SessionEntry, n: int, min_window: int | None, where: tuple[str, int]) -> None:
    """The entry's valid span fits the session's ``n`` rows (and one window, if given)."""
    if e.valid_stop > n:
        raise InputError(f"valid_stop {e.valid_stop} is beyond the {n} rows of {e.file}", *where)
    if min_window is not None and e.valid_stop - e.valid_start < min_window:
        raise InputError(
            f"valid span of {e.valid_stop - e.valid_start} rows is shorter than "
            f"one window of {min_window}",
            *where,
        )


@dataclass(frozen=True)
class _LoadPlan:
    """What loading the sessions needs besides the entries."""

    src: SessionSource
    store: cache.SessionCache
    entry_display: str
    min_window: int | None
    progress: bool


def load_sessions(
    plan: _LoadPlan, numbered: list[tuple[int, SessionEntry]], rep: _Problems
) -> tuple[list[np.ndarray], float | None]:
    """Every entry's samples, checked against its entry and the first session's rate.

    Returns:
        The signals (those that loaded) and the sample rate (None if none loaded).
    """
    rate = _Rate()
    signals: list[np.ndarray] = []
    bar = _progress_bar(plan.progress, len(numbered))
    # Sessions load on a small thread pool: hashing, numpy checks and the cache write
    # are serial stretches that leave cores idle between pyarrow's parallel parses
    # (all of them release the GIL). Results are consumed in entry order, so errors
    # come out in the same order as with a plain loop.
    pool = ThreadPoolExecutor(max_workers=_LOAD_WORKERS)
    futures = [
        pool.submit(load_session, plan.src, e, plan.store, plan.entry_display, row)
        for row, e in numbered
    ]
    try:
        for (row, e), fut in zip(numbered, futures, strict=True):
            try:
                arr, fs = fut.result()
                rate.check(fs, e.file, display_of(plan.src, e))
                _check_span(e, arr.shape[0], plan.min_window, (plan.entry_display, row))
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
        plan.store.flush()
    return signals, rate.fs


def load_checked(
    path: str | Path,
    cache_dir: str | Path | None,
    progress: bool,
    min_window: int | None,
    report: Reporter,
) -> Dataset | None:
    """Load and check a data set, sending each problem to ``report`` (which may raise).

    :func:`load_dataset` raises at the first problem; ``brakedist validate`` collects them.
    First the tables are found (:func:`find_tables`), then the sessions are loaded
    (:func:`load_sessions`).

    Args:
        path: a data set folder or zip.
        cache_dir: the session cache folder; None means the default.
        progress: show a progress bar over sessions (on stderr).
        min_window: if given, every valid span must hold at least this many rows.
        report: called with each problem.

    Returns:
        The data set, or None where any problem was reported.
    """
    root = Path(path)
    rep = _Problems(report)
    try:
        root_real = root.resolve()
    except (OSError, RuntimeError):
        root_real = root.absolute()
    src = SessionSource(str(root), root_real)
    try:
        try:
            tables = find_tables(root, root_real, src)
        except InputError as err:
            rep(err)
            return None
        numbered = parse_data_entry(tables.entry_text, tables.entry_display, rep)
        entries = [e for _, e in numbered]
        truth = _truth_for(tables, entries, rep)
        plan = _LoadPlan(
            src, cache.SessionCache(cache_dir), tables.entry_display, min_window, progress
        )
        signals, fs = load_sessions(plan, numbered, rep)
    finally:
        src.close()
    if rep.n or fs is None:
        return None
    return Dataset(root, entries, fs, signals, truth)


def _progress_bar(enabled: bool, total: int):
    if not enabled:
        return None
    # rich (~60 ms) loads only when a bar is asked for: scripts and tests never pay for it.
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
    ds = load_checked(path, cache_dir, progress, min_window, raise_error)
    if ds is None:  # only when nothing raised yet nothing loaded
        raise InputError("no sessions", path)
    return ds
