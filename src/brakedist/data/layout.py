"""The data contract (README "Data layout"): the facts every reader and writer shares.

```
DATASET/
  data_entry.csv           label_ft,file,valid_start,valid_stop,speed_mph[,surface]
                           [,measured_speed_mph]
  brake_data_csv/          or brake_data_csv.zip holding the same files
    <session>.csv          time_s,ax_g,ay_g,az_g
  truth.csv                simulator only
```

Here: the column names, the paper's window length and rate, the rows of the two tables,
the window arithmetic (equal windows, 50 % overlap), and the limits on hostile input with
the bounded readers that enforce them. Row numbers in errors are 1-based data rows (the
header is not counted), so session row ``r`` is sample index ``r - 1`` and
``valid_start``/``valid_stop`` are 0-based. Every problem raises
:class:`~brakedist.errors.InputError`.

Hostile input is bounded: no file is read past its cap, a zip member is inflated in chunks
and never past its cap, error lines quote at most a short excerpt of the input, and every
file of a data set must resolve inside its folder.
"""

from __future__ import annotations

import math
import os
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from brakedist.errors import InputError, excerpt

SURFACES = ("asphalt", "concrete")
#: The accelerometer channels, in axis order: every reader looks for these names.
CHANNELS = ("ax_g", "ay_g", "az_g")
#: Share of the sample rate a recorder's anti-alias filter leaves clean (a delta-sigma ADC's
#: decimation filter is flat to about 0.45 fs; the simulated sensor's as well): the top of
#: every band the models, the input guards and the diagnosis read.
BAND_TOP_FRACTION = 0.45
SESSION_HEADER = ("time_s", *CHANNELS)
ENTRY_COLUMNS = ("label_ft", "file", "valid_start", "valid_stop", "speed_mph")
#: Optional columns, by header only: ``measured_speed_mph`` is a recording's speed channel
#: (median over the valid span, written by ``brakedist import``); empty where none.
ENTRY_OPTIONAL = ("surface", "measured_speed_mph")
TRUTH_COLUMNS = ("file", "surface", "speed_mps", "mu", "true_distance_ft", "expected_distance_ft")
SESSIONS_DIR = "brake_data_csv"

#: The paper's window: 6288 samples (about 0.25 s at 25 kHz), the 1D models' input.
PAPER_LENGTH = 6288
#: The paper's 2D input: 10,000 samples, reshaped row by row to 3 x 100 x 100.
PAPER_LENGTH_2D = 10_000
#: The paper's sample rate, Hz (PCB 356A02 at 25 kHz).
PAPER_SAMPLE_RATE = 25_000.0
#: Window lengths reported by the summary by default (the 1D and 2D models' inputs).
SUMMARY_LENGTHS = (PAPER_LENGTH, PAPER_LENGTH_2D)
#: Relative tolerance of the clock check, on top of the 9-decimal rounding of time_s.
CLOCK_RTOL = 1e-3
CLOCK_ATOL = 2e-9

# ---- limits on hostile input ---------------------------------------------------------
# Sizes are checked before reading (a file's size, a zip member's declared size) and again
# while inflating, so a zip bomb costs one chunk of memory, not its inflated size.

#: Largest session CSV, in bytes (loose file, or zip member once inflated): about 5.8 M
#: rows of the writer's ~46 bytes, 3.9 min at 25 kHz (the paper's sessions are 8-15 s).
#: ``$BRAKEDIST_MAX_SESSION_MB`` raises or lowers it.
MAX_SESSION_BYTES = 256 << 20
#: Largest data_entry.csv or truth.csv, in bytes (~1 M sessions).
MAX_TABLE_BYTES = 64 << 20
#: Longest line of a session CSV file, in bytes (a row of four numbers is ~46); a longer one
#: is refused with its row. A stream's lines have their own cap,
#: :data:`brakedist.io.MAX_STREAM_LINE_BYTES`, past which a line is one unreadable row.
MAX_SESSION_LINE_BYTES = 1024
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


def too_big(size: int, cap: int, what: str) -> str:
    """The error text for ``what`` of ``size`` bytes over the ``cap``."""
    return f"{what} of {size:,} bytes is larger than the limit of {cap:,} bytes" + (
        " ($BRAKEDIST_MAX_SESSION_MB)" if what.startswith("session") else ""
    )


def read_file_capped(path: Path, cap: int, display: str, what: str) -> bytes:
    """A file's bytes, refused before reading when it is larger than ``cap``."""
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size > cap:
                raise InputError(too_big(size, cap, what), display)
            data = fh.read(cap + 1)  # a file that grew meanwhile is still cut at the cap
    except FileNotFoundError:
        raise InputError("file not found", display) from None
    except IsADirectoryError:
        raise InputError("is a folder, expected a CSV file", display) from None
    except OSError as err:
        raise InputError(f"cannot read ({err.strerror})", display) from None
    if len(data) > cap:
        raise InputError(too_big(len(data), cap, what), display)
    return data


def read_member_capped(
    zf: zipfile.ZipFile, info: zipfile.ZipInfo, cap: int, display: str, what: str
) -> bytearray:
    """A zip member's bytes, inflated chunk by chunk and never past ``cap``.

    The declared size is checked first (a bomb is refused without inflating anything);
    the running count guards against a member that inflates past what it declares.
    """
    if info.file_size > cap:
        raise InputError(too_big(info.file_size, cap, what) + " once inflated", display)
    buf = bytearray()
    try:
        with zf.open(info) as fh:
            while chunk := fh.read(_CHUNK):
                buf += chunk
                if len(buf) > cap:
                    raise InputError(too_big(len(buf), cap, what) + " once inflated", display)
    except (zipfile.BadZipFile, OSError, EOFError, zlib.error, RuntimeError) as err:
        # RuntimeError: an encrypted member; NotImplementedError: an unknown compression.
        raise InputError(f"cannot read from the zip ({excerpt(str(err), 100)})", display) from None
    except NotImplementedError as err:
        raise InputError(f"cannot read from the zip ({excerpt(str(err), 100)})", display) from None
    return buf


def inside_root(path: Path, root_real: Path) -> bool:
    """Whether ``path``, with every link followed, lies inside ``root_real`` (resolved)."""
    try:
        return path.resolve().is_relative_to(root_real)
    except (OSError, RuntimeError):  # a link loop
        return False


def check_member_name(name: str, file: str, row: int | None = None) -> None:
    """Reject absolute paths and ``..`` (paths outside the data set / zip-slip)."""
    p = PurePosixPath(name.replace("\\", "/"))
    if (
        name.startswith(("/", "\\"))
        or (len(name) > 1 and name[1] == ":")
        or ".." in p.parts
        or "\\" in name
    ):
        raise InputError(f"path {excerpt(name)} points outside the data set", file, row)


Reporter = Callable[[InputError], None]


def raise_error(err: InputError) -> None:
    """The :data:`Reporter` that stops at the first problem."""
    raise err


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
        measured_speed_mph: the recording's measured speed (its speed channel's median over
            the valid span), or None where the recording carries none.
    """

    label_ft: float
    file: str
    valid_start: int
    valid_stop: int
    speed_mph: float
    surface: str
    measured_speed_mph: float | None = None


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


def norm_surface(value: str) -> str:
    """``asphalt`` or ``concrete`` (any case, padded), else ``unknown``."""
    v = value.strip().lower()
    return v if v in SURFACES else "unknown"


# ---- windows: equal spans, 50 % overlap (the paper's) ----------------------------------


def _hop(L: int, hop: int | None) -> int:
    h = L // 2 if hop is None else int(hop)
    if L < 1 or h < 1:
        raise InputError(f"window length {L} and hop {h} must both be >= 1")
    return h


def window_count(n: int, L: int, hop: int | None = None) -> int:
    """Number of windows of length ``L`` in ``n`` samples: floor((n - L) / hop) + 1.

    Args:
        n: samples in the span.
        L: window length in samples.
        hop: step between window starts; None means ``L // 2`` (50 % overlap).

    Returns:
        The count, 0 when ``n < L``.
    """
    h = _hop(L, hop)
    return 0 if n < L else (n - L) // h + 1


def window_starts(n: int, L: int, hop: int | None = None) -> np.ndarray:
    """Starts of the windows in a span of ``n`` samples, relative to the span's start.

    Args:
        n: samples in the span.
        L: window length in samples.
        hop: step between window starts; None means ``L // 2``.

    Returns:
        int64 array of length :func:`window_count` (n, L, hop).
    """
    h = _hop(L, hop)
    return np.arange(window_count(n, L, h), dtype=np.int64) * h


def sweep_lengths() -> list[int]:
    """The paper's 21 window lengths: ``ceil(geomspace(100, 25000, 21))``; contains 6288.

    Returns:
        Increasing lengths in samples.
    """
    return [int(math.ceil(v)) for v in np.geomspace(100, 25000, 21)]


# ---- the clock: uniform sampling, the rate read from it --------------------------------


def rate_from_clock(t: np.ndarray, name: str) -> float:
    """The sample rate of a uniform, increasing clock.

    Args:
        t: float64 times in s, finite, at least 2.
        name: the file, for errors.

    Returns:
        ``(n - 1) / (t_last - t_first)`` in Hz, snapped to a whole number of Hz when within
        1 ppm of one.

    Raises:
        InputError: a clock that does not increase, or is not uniform (naming the row:
            1-based, row r is sample r - 1).
    """
    n = t.shape[0]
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
    return fs
