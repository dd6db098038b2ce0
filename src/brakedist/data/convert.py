"""``brakedist import``: a data set of recordings -> the paper's CSV layout at one rate.

The source is a data set folder whose ``data_entry.csv`` names session files of any kind
this package reads (MDF4, TDMS, WAV, the contract's CSV, or a CSV with a column map). Each
session is read, converted to g, resampled to the target rate with
``scipy.signal.resample_poly`` where its rate differs, and written as a session CSV; its
valid span is moved to the same times at the new rate (start rounded up, stop down, so the
span never grows past what was marked valid). ``truth.csv`` travels along. An MDF4
recording's speed channel (:mod:`brakedist.data.speed_channel`) becomes the session's
``measured_speed_mph``: its median over the valid span.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path, PurePosixPath

import numpy as np

from brakedist.data import formats
from brakedist.data.index_files import read_data_entry, read_truth
from brakedist.data.layout import (
    PAPER_SAMPLE_RATE,
    SESSIONS_DIR,
    SessionEntry,
    check_member_name,
    max_session_bytes,
    read_file_capped,
)
from brakedist.data.resample import resample, resample_ratio
from brakedist.data.session import read_session_csv
from brakedist.data.speed_channel import measured_speed_mph
from brakedist.data.writer import session_csv_bytes, write_dataset
from brakedist.errors import InputError, excerpt

__all__ = ["import_dataset", "read_any"]


def read_any(
    data: bytes,
    name: str,
    columns: formats.ChannelMap | None = None,
    units: str | None = None,
) -> tuple[np.ndarray, float]:
    """One session file of any supported kind, with an optional column map and unit.

    Args:
        data: the file's bytes.
        name: its name (the suffix picks the reader), used in errors.
        columns: axis and time names; None: the contract's names.
        units: ``g`` or ``m/s2``, or None.

    Returns:
        ``(signal, fs)``: float32 (n, 3) in g and the rate in Hz.

    Raises:
        InputError: see the readers in :mod:`brakedist.data.formats`.
    """
    if formats.is_recording(name):
        return formats.read_recording(data, name, columns=columns, units=units)
    if columns is None and formats.parse_units(units) in (None, "g"):
        return read_session_csv(data, name)  # the contract's own CSV: the strict reader
    return formats.read_mapped_csv(
        data, name, columns or formats.ChannelMap("time_s"), formats.parse_units(units)
    )


def _check_output_size(sig: np.ndarray, n_new: int, fs: float, display: str, row: int) -> None:
    """Refuse, before anything is written, a session whose CSV the reader would refuse.

    Its size is estimated from the CSV of up to 4096 of its rows, spread over the session,
    times its row count at the new rate; the writer checks the exact size as it writes.
    """
    cap = max_session_bytes()
    if n_new * 72 <= cap:  # no row is longer: a time, three float32 values of <= 15 chars
        return
    step = max(1, sig.shape[0] // 4096)
    sample = sig[::step][:4096]
    per_row = len(session_csv_bytes(sample, fs)) / sample.shape[0]
    estimate = int(n_new * per_row)
    if estimate > cap:
        raise InputError(
            f"converted to {fs:g} Hz this session is {n_new:,} rows, a CSV of about "
            f"{estimate:,} bytes, over the reader's limit of {cap:,} bytes "
            "($BRAKEDIST_MAX_SESSION_MB); import at a lower --sample-rate",
            display,
            row,
        )


def _csv_name(file: str) -> str:
    p = PurePosixPath(file)
    return str(p.with_suffix(".csv"))


class _Source:
    """The source data set: its entries, its truth, and how its session files are read."""

    def __init__(self, root: Path, columns: str | None, units: str | None):
        self.root = root
        self.cmap = formats.ChannelMap.parse(columns) if columns is not None else None
        self.unit = formats.parse_units(units)
        self.entries = read_data_entry(root / "data_entry.csv")
        truth_path = root / "truth.csv"
        self.truth = read_truth(truth_path) if truth_path.is_file() else None
        self.sessions = (root / SESSIONS_DIR).resolve()
        self.entry_display = str(root / "data_entry.csv")
        self.axis = (self.cmap or formats.ChannelMap()).axes[0]

    def read_bytes(self, i: int, e: SessionEntry) -> tuple[bytes, str]:
        """Entry ``i``'s file and how to name it; it must resolve inside the data set."""
        check_member_name(e.file, self.entry_display, i + 1)
        path = (self.sessions / e.file).resolve()
        # The layout's rule: a session must resolve inside its data set (never named).
        if not path.is_relative_to(self.sessions):
            raise InputError(
                f"{excerpt(e.file)} leads outside the data set; refused", self.entry_display, i + 1
            )
        if not path.is_file():
            raise InputError(f"{excerpt(e.file)} is missing", self.entry_display, i + 1)
        display = str(self.root / SESSIONS_DIR / e.file)
        return read_file_capped(path, max_session_bytes(), display, "session file"), display

    def read(self, i: int, e: SessionEntry) -> tuple[np.ndarray, float]:
        return read_any(*self.read_bytes(i, e), self.cmap, self.unit)


def _planned_entry(
    source: _Source, i: int, e: SessionEntry, sample_rate: float, speed_channel: str | None
) -> tuple[SessionEntry, bool]:
    """Pass 1 on one session: its entry at the new rate (CSV name, moved span, measured
    speed), and whether it is an MDF4 recording. The signal is read and let go."""
    row = i + 1
    data, display = source.read_bytes(i, e)
    sig, fs = read_any(data, display, source.cmap, source.unit)
    measured = e.measured_speed_mph
    is_mdf = formats.RECORDING_SUFFIXES.get(PurePosixPath(e.file.lower()).suffix) == "mdf"
    if is_mdf:
        got = measured_speed_mph(
            data, display, e.valid_start, e.valid_stop, axis=source.axis, channel=speed_channel
        )
        measured = measured if got is None else got
    del data
    up, down = resample_ratio(fs, sample_rate, e.file)
    n_new = -(-sig.shape[0] * up // down)  # resample_poly's length: ceil(n up / down)
    _check_output_size(sig, n_new, sample_rate, source.entry_display, row)
    start = -(-e.valid_start * up // down)
    stop = min(n_new, e.valid_stop * up // down)
    if stop <= start:
        raise InputError(f"valid span vanishes at {sample_rate:g} Hz", source.entry_display, row)
    entry = replace(
        e, file=_csv_name(e.file), valid_start=start, valid_stop=stop, measured_speed_mph=measured
    )
    return entry, is_mdf


def _planned_entries(
    source: _Source, sample_rate: float, speed_channel: str | None
) -> list[SessionEntry]:
    """Pass 1: every file's rate and length, so data_entry.csv (written first) holds the
    moved spans; only one session is in memory at a time, in either pass."""
    new_entries, names, n_mdf = [], {}, 0
    for i, e in enumerate(source.entries):
        entry, is_mdf = _planned_entry(source, i, e, sample_rate, speed_channel)
        n_mdf += is_mdf
        name = entry.file
        if name in names:
            raise InputError(
                f"{excerpt(e.file)} and {excerpt(names[name])} would both become {name}",
                source.entry_display,
                i + 1,
            )
        names[name] = e.file
        new_entries.append(entry)
    if speed_channel is not None and not n_mdf:
        raise InputError(
            "--speed-channel: no session is an MDF4 recording (.mf4, .mdf)", source.root
        )
    return new_entries


def import_dataset(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    columns: str | None = None,
    units: str | None = None,
    sample_rate: float = PAPER_SAMPLE_RATE,
    force: bool = False,
    progress: Callable[[str], None] | None = None,
    speed_channel: str | None = None,
) -> Path:
    """Convert a data set of recordings to the paper's CSV layout at ``sample_rate``.

    Args:
        src: the source data set folder (``data_entry.csv`` and ``brake_data_csv/``).
        out: the data set folder to write (new or empty unless ``force``).
        columns: ``t,x,y,z`` channel names (``--columns``); None: ``ax_g, ay_g, az_g``.
        units: ``g`` or ``m/s2`` for channels that declare no unit (``--units``).
        sample_rate: the rate every session is resampled to, Hz.
        force: replace an existing data set at ``out``.
        progress: called with each session's file name as it is converted.
        speed_channel: the MDF4 speed channel (``--speed-channel``); None: the first of
            :data:`brakedist.data.speed_channel.SPEED_NAMES` found, if any. Its median over the
            valid span is written as ``measured_speed_mph``; sessions without one (and
            TDMS, WAV, CSV files) keep the source's value, empty if none.

    Returns:
        The written data set folder.

    Raises:
        InputError: a source that is not a data set folder, a session that cannot be read
            (missing channel, unit that is not an acceleration, unknown rate), a rate that
            cannot be resampled, two sessions that would share a CSV name, a valid span
            that vanishes at the new rate, or a speed channel that is named but absent, is
            in no speed unit, or does not cover the valid span.
    """
    root = Path(src)
    if not (root / "data_entry.csv").is_file() or not (root / SESSIONS_DIR).is_dir():
        raise InputError(
            f"not a data set folder (data_entry.csv and {SESSIONS_DIR}/ are needed)", root
        )
    if not (math.isfinite(sample_rate) and sample_rate > 0):
        raise InputError(f"--sample-rate must be positive, got {sample_rate:g}")
    source = _Source(root, columns, units)
    entries = source.entries
    new_entries = _planned_entries(source, sample_rate, speed_channel)
    by_new = {ne.file: (i, e) for i, (ne, e) in enumerate(zip(new_entries, entries, strict=True))}

    def signal(name: str) -> np.ndarray:
        i, e = by_new[name]
        sig, fs = source.read(i, e)
        if progress is not None:
            progress(e.file)
        return resample(sig, fs, sample_rate, e.file)

    new_truth = None
    if source.truth is not None:
        truth = source.truth
        new_truth = [
            replace(truth[e.file], file=_csv_name(e.file)) for e in entries if e.file in truth
        ]
    return write_dataset(out, new_entries, signal, sample_rate, truth=new_truth, force=force)
