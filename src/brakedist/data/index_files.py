"""The two tables of a data set: ``data_entry.csv`` and ``truth.csv``, parsed and written.

Each parser reports every bad row (to a :data:`~brakedist.data.layout.Reporter`, which
may raise or collect), so ``brakedist validate`` lists all problems at once and a load
stops at the first.
"""

from __future__ import annotations

import csv
import io
import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from brakedist.data.layout import (
    ENTRY_COLUMNS,
    ENTRY_OPTIONAL,
    MAX_FIELD_CHARS,
    MAX_LABEL_FT,
    MAX_TABLE_BYTES,
    TRUTH_COLUMNS,
    Reporter,
    SessionEntry,
    TruthRow,
    check_member_name,
    norm_surface,
    raise_error,
    read_file_capped,
)
from brakedist.errors import InputError, excerpt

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


def decode_table(data: bytes | bytearray, display: str) -> str:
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


def read_table_text(path: Path, display: str) -> str:
    """The text of a data_entry.csv or truth.csv file, read within ``MAX_TABLE_BYTES``."""
    return decode_table(read_file_capped(path, MAX_TABLE_BYTES, display, "file"), display)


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


def _measured(text: str, file: str, row: int) -> float | None:
    """The optional ``measured_speed_mph`` cell: empty -> None, else a positive number."""
    if not text.strip():
        return None
    v = _float(text, "measured_speed_mph", file, row)
    if v <= 0:
        raise InputError(f"measured_speed_mph {v:g} is not positive", file, row)
    return v


# ---- data_entry.csv -----------------------------------------------------------------


def _header_problem(cols: list[str], known: set[str]) -> str | None:
    """What is wrong with a header row (missing, unexpected, repeated columns), or None."""
    missing = [c for c in ENTRY_COLUMNS if c not in cols]
    extra = [c for c in cols if c not in known]
    dup = [c for c, n in Counter(cols).items() if n > 1]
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
    return "; ".join(parts) or None


def _entry_columns(numbered: list[tuple[int, list[str]]], display: str):
    """The columns, the data rows and the line index of data row 1 (blank lines count).

    Raises:
        InputError: a bad header, or no header and neither 5 nor 6 columns.
    """
    first = [c.strip().lower() for c in numbered[0][1]]
    known = set(ENTRY_COLUMNS) | set(ENTRY_OPTIONAL)
    if any(c in known for c in first):
        problem = _header_problem(first, known)
        if problem:
            raise InputError("header: " + problem, display)
        return first, numbered[1:], numbered[0][0] + 1
    # No header: the paper's order label, file, valid start, valid stop, speed[, surface].
    n = len(numbered[0][1])
    if n not in (5, 6):
        raise InputError(
            f"no header and {n} columns; expected label_ft,file,valid_start,"
            "valid_stop,speed_mph[,surface]",
            display,
            1,
        )
    return list(ENTRY_COLUMNS) + (["surface"] if n == 6 else []), numbered, 0


def _label(text: str, display: str, row: int) -> float:
    label = _float(text, "label_ft", display, row)
    if label <= 0:
        raise InputError(f"label_ft {label:g} is not positive", display, row)
    if label > MAX_LABEL_FT:
        raise InputError(
            f"label_ft {label:g} is above {MAX_LABEL_FT:g} ft, farther than any car "
            "needs to stop (a unit or parsing error?)",
            display,
            row,
        )
    return label


def _span(rec: dict[str, str], display: str, row: int) -> tuple[int, int]:
    start = _int(rec["valid_start"], "valid_start", display, row)
    stop = _int(rec["valid_stop"], "valid_stop", display, row)
    if start < 0 or stop < 0:
        raise InputError(f"negative index (valid_start {start}, valid_stop {stop})", display, row)
    if stop <= start:
        raise InputError(
            f"valid_stop {stop} is not after valid_start {start} (reversed or empty span)",
            display,
            row,
        )
    return start, stop


def _entry(
    cells: list[str], cols: list[str], display: str, row: int, seen: dict[str, int]
) -> SessionEntry:
    """One data row as an entry (InputError naming the row and the cell at fault); ``seen``
    maps each file named so far to its row."""
    if len(cells) != len(cols):
        raise InputError(f"expected {len(cols)} columns, found {len(cells)}", display, row)
    rec = dict(zip(cols, cells, strict=True))
    label = _label(rec["label_ft"], display, row)
    name = rec["file"].strip()
    if not name:
        raise InputError("file name is empty", display, row)
    check_member_name(name, display, row)
    start, stop = _span(rec, display, row)
    speed = _float(rec["speed_mph"], "speed_mph", display, row)
    if speed <= 0:
        raise InputError(f"speed_mph {speed:g} is not positive", display, row)
    if name in seen:
        raise InputError(
            f"duplicate file {excerpt(name)} (first at row {seen[name]})", display, row
        )
    seen[name] = row
    surface = norm_surface(rec.get("surface", ""))
    measured = _measured(rec.get("measured_speed_mph", ""), display, row)
    return SessionEntry(label, name, start, stop, speed, surface, measured)


def parse_data_entry(text: str, display: str, report: Reporter) -> list[tuple[int, SessionEntry]]:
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
    try:
        cols, data, offset = _entry_columns(numbered, display)
    except InputError as err:
        report(err)
        return []
    entries: list[tuple[int, SessionEntry]] = []
    seen: dict[str, int] = {}
    for line_idx, cells in data:
        row = line_idx - offset + 1
        try:
            entries.append((row, _entry(cells, cols, display, row, seen)))
        except InputError as err:
            report(err)
    if not data:
        report(InputError("no sessions (header only)", display))
    return entries


def read_data_entry(path: str | Path) -> list[SessionEntry]:
    """Read ``data_entry.csv``.

    Columns are found by header name (``label_ft,file,valid_start,valid_stop,speed_mph``
    and optionally ``surface`` and ``measured_speed_mph``, which may be empty); a file
    without a header row is read in the paper's order.

    Args:
        path: the CSV file.

    Returns:
        One entry per session, in file order.

    Raises:
        InputError: on the first bad row or a bad header, naming the file and row.
    """
    path = Path(path)
    text = read_table_text(path, str(path))
    return [e for _, e in parse_data_entry(text, str(path), raise_error)]


def parse_truth(text: str, display: str) -> dict[str, TruthRow]:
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
        out[name] = TruthRow(file=name, surface=norm_surface(rec["surface"]), **nums)
    return out


def read_truth(path: str | Path) -> dict[str, TruthRow]:
    """Read the simulator's ``truth.csv``.

    Args:
        path: the CSV file.

    Returns:
        Rows keyed by session file name.
    """
    path = Path(path)
    return parse_truth(read_table_text(path, str(path)), str(path))


def entry_csv_text(entries: Sequence[SessionEntry]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    # The measured speed only where some session has one: today's data sets are unchanged.
    measured = any(e.measured_speed_mph is not None for e in entries)
    w.writerow([*ENTRY_COLUMNS, "surface", *(["measured_speed_mph"] if measured else [])])
    for e in entries:
        cells = [f"{e.label_ft:g}", e.file, e.valid_start, e.valid_stop, f"{e.speed_mph:g}"]
        cells.append(e.surface)
        if measured:
            m = e.measured_speed_mph
            cells.append("" if m is None else f"{m:.6g}")
        w.writerow(cells)
    return buf.getvalue()


def truth_csv_text(truth: Sequence[TruthRow]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TRUTH_COLUMNS)
    for r in truth:
        w.writerow([r.file, r.surface] + [repr(float(getattr(r, c))) for c in TRUTH_COLUMNS[2:]])
    return buf.getvalue()
