"""A loaded data set (:class:`Dataset`) and :func:`load_dataset`, which checks the contract.

Sessions are parsed once into the content-keyed cache and memory-mapped from it; a load
either returns a whole, consistent data set or raises (or reports) every problem.
"""

from __future__ import annotations

import os
import zipfile
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from brakedist.data import cache
from brakedist.data.contract import (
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
from brakedist.data.rows import decode_table, parse_data_entry, parse_truth, read_table_text
from brakedist.data.session import (
    SessionSource,
    display_of,
    find_zip_prefix,
    load_session,
    open_zip,
)
from brakedist.errors import InputError, excerpt

#: Sessions loaded at once (see load_checked).
_LOAD_WORKERS = max(1, min(4, os.cpu_count() or 1))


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


def load_checked(
    path: str | Path,
    cache_dir: str | Path | None,
    progress: bool,
    min_window: int | None,
    report: Reporter,
) -> Dataset | None:
    """Load and check a data set, sending each problem to ``report`` (which may raise).

    :func:`load_dataset` raises at the first problem; ``brakedist validate`` collects them.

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
    n_problems = 0

    def rep(err: InputError) -> None:
        nonlocal n_problems
        n_problems += 1
        report(err)

    try:
        root_real = root.resolve()
    except (OSError, RuntimeError):
        root_real = root.absolute()
    src = SessionSource(str(root), root_real)
    truth_text: tuple[str, str] | None = None

    def inside(p: Path) -> Path:
        # data_entry.csv, truth.csv and the sessions' folder or zip obey the sessions' rule.
        if p.exists() and not inside_root(p, root_real):
            raise InputError("is a link that leads outside the data set; refused", p)
        return p

    try:
        if root.is_dir():
            entry_path = inside(root / "data_entry.csv")
            entry_display = str(entry_path)
            entry_text = read_table_text(entry_path, entry_display)
            if inside(root / SESSIONS_DIR).is_dir():
                src.folder = root / SESSIONS_DIR
            elif inside(root / f"{SESSIONS_DIR}.zip").is_file():
                src.open_zip(root / f"{SESSIONS_DIR}.zip", ("", f"{SESSIONS_DIR}/"))
            else:
                raise InputError(f"neither {SESSIONS_DIR}/ nor {SESSIONS_DIR}.zip found", root)
            if inside(root / "truth.csv").is_file():
                truth_text = (
                    read_table_text(root / "truth.csv", str(root / "truth.csv")),
                    str(root / "truth.csv"),
                )
        elif root.is_file() and zipfile.is_zipfile(root):
            with open_zip(root) as zf:
                for info in zf.infolist():
                    check_member_name(info.filename, str(root))
                prefix = find_zip_prefix(zf, root)
                entry_display = f"{root}:{prefix}data_entry.csv"
                names = set(zf.namelist())
                entry_text = decode_table(
                    read_member_capped(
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
                        decode_table(
                            read_member_capped(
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
        numbered = parse_data_entry(entry_text, entry_display, rep)
        entries = [e for _, e in numbered]
        rows = [r for r, _ in numbered]
        truth = None
        if truth_text is not None:
            try:
                truth = parse_truth(*truth_text)
                missing = [e.file for e in entries if e.file not in truth]
                if missing:
                    raise InputError(
                        f"no row for {len(missing)} session(s), first {excerpt(missing[0])}",
                        truth_text[1],
                    )
            except InputError as err:
                rep(err)
        store = cache.SessionCache(cache_dir)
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
            pool.submit(load_session, src, e, store, entry_display, row)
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
                            display_of(src, e),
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
