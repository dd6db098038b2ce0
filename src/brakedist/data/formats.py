"""Readers for the files test engineers record: MDF4, TDMS, WAV, and CSV with a column map.

Every reader returns what :func:`brakedist.data.session.read_session_csv` returns: a
C-contiguous float32 ``(n, 3)`` array in g (ax, ay, az) and the sample rate in Hz, so a
recording can stand wherever a session CSV does (``predict``, a ``data_entry.csv`` row
whose ``file`` ends in ``.mf4``, ``.mdf``, ``.tdms`` or ``.wav``, ``brakedist import``).

- **MDF4** (asammdf): channels found by name in any group; the clock is the channel's
  master (time) channel; the unit is the channel's own.
- **TDMS** (npTDMS, LabVIEW): channels found by name in any group; the clock is the
  waveform's ``wf_increment`` property, or a named time channel; the unit is the NI
  ``unit_string`` property.
- **WAV** (soundfile): exactly three channels, taken in axis order (ax, ay, az); the rate
  is the header's; samples must be floating point (integer PCM carries no physical scale).
- **CSV** with a column map: any header; the clock is the named time column.

Channels are looked up as ``ax_g, ay_g, az_g`` unless a :class:`ChannelMap` names others.
Units are ``g`` or ``m/s2`` (converted with standard gravity); a unit the file declares
wins, and one that is neither (volts, counts) is refused rather than guessed.

The three libraries are the optional ``formats`` extra; each is imported when its first
file is read, so CSV-only use needs none of them.
"""

from __future__ import annotations

import gc
import importlib
import io
import logging
import math
import sys
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import PurePosixPath
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from brakedist.data import blockscan
from brakedist.data.layout import CHANNELS, rate_from_clock
from brakedist.errors import InputError, excerpt
from brakedist.units import G

#: Suffix -> reader name of the recording formats (anything else is read as a CSV).
RECORDING_SUFFIXES = {".mf4": "mdf", ".mdf": "mdf", ".tdms": "tdms", ".wav": "wav"}

_G_NAMES = {"g", "gn", "g0", "g_n"}
_MPS2_NAMES = {"m/s2", "m/s^2", "m/s²", "m s-2", "m*s-2", "ms-2", "m/s/s", "mps2", "m/(s^2)"}
_PIP = "pip install 'brakedist[formats]'"


def parse_units(text: str | None) -> str | None:
    """The canonical unit name, ``"g"`` or ``"m/s2"``, of a unit string.

    Args:
        text: a unit as written (``g``, ``m/s^2``, ``m/s²`` ...); None or blank: none.

    Returns:
        ``"g"``, ``"m/s2"`` or None (no unit given).

    Raises:
        InputError: a unit that is not an acceleration in g or m/s2.
    """
    if text is None or not str(text).strip():
        return None
    t = str(text).strip()
    if t.lower() in _G_NAMES:
        return "g"
    if t.lower().replace(" ", "") in {u.replace(" ", "") for u in _MPS2_NAMES}:
        return "m/s2"
    raise InputError(f"unit {excerpt(t)} is not an acceleration: use g or m/s2")


@dataclass(frozen=True)
class ChannelMap:
    """Which channels (columns) hold the clock and the three axes.

    Attributes:
        time: the time channel (s); None where the format carries the clock itself
            (MDF4's master channel, a TDMS waveform, a WAV header).
        axes: the ax, ay, az channels, in that order.
    """

    time: str | None = None
    axes: tuple[str, str, str] = CHANNELS

    @classmethod
    def parse(cls, text: str | None) -> ChannelMap:
        """Read ``--columns t,x,y,z`` (the time name may be left empty: ``,x,y,z``).

        Args:
            text: four comma-separated names, or None for the defaults.

        Returns:
            The map.

        Raises:
            InputError: not four names, or an axis name left empty.
        """
        if text is None:
            return cls()
        parts = [p.strip() for p in str(text).split(",")]
        if len(parts) != 4 or not all(parts[1:]):
            raise InputError(
                f"--columns needs four names t,x,y,z (t may be empty), got {excerpt(text)}"
            )
        return cls(parts[0] or None, (parts[1], parts[2], parts[3]))


def is_recording(name: str) -> bool:
    """Whether a file name has a recording suffix (MDF4, TDMS, WAV) rather than CSV.

    Args:
        name: the file name (or a display name ending in it).
    """
    return PurePosixPath(str(name).lower()).suffix in RECORDING_SUFFIXES


def _library(module: str, fmt: str) -> Any:
    """Import a reader's library on first use: the ``formats`` extra is optional."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise InputError(f"reading {fmt} files needs the '{module}' package: {_PIP}") from None


@contextmanager
def _quiet(logger: str) -> Iterator[None]:
    """Keep a reader library's own complaints off stderr: our error is the one line.

    asammdf's ``MDF4.__del__`` raises on a half-opened file ("Exception ignored in ..."
    and a traceback at collection), and the libraries log and warn: npTDMS gives each of
    its module loggers (``nptdms.reader`` ...) a level and a stderr handler of its own, so
    muting the package's logger alone does not reach them. While reading, every logger
    of the package is disabled, warnings are ignored, and the unraisable hook is a no-op;
    the half-built objects are collected before all of it is put back.
    """
    names = [logger] + [
        n for n in list(logging.Logger.manager.loggerDict) if n.startswith(logger + ".")
    ]
    logs = [logging.getLogger(n) for n in names]
    disabled, hook = [log.disabled for log in logs], sys.unraisablehook
    for log in logs:
        log.disabled = True
    sys.unraisablehook = lambda _unraisable: None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        gc.collect()
        sys.unraisablehook = hook
        for log, was in zip(logs, disabled, strict=True):
            log.disabled = was


# ---- units -----------------------------------------------------------------------------


def _scale(declared: Any, requested: str | None, channel: str, name: str) -> float:
    """g per unit of a channel: the unit it declares, else the one requested, else g."""
    try:
        unit = parse_units(None if declared is None else str(declared))
    except InputError:
        raise InputError(
            f"channel {excerpt(channel)} is in {excerpt(str(declared))}, not an acceleration "
            "in g or m/s2",
            name,
        ) from None
    if unit is not None and requested is not None and unit != requested:
        raise InputError(
            f"channel {excerpt(channel)} declares {unit} but --units says {requested}", name
        )
    unit = unit or requested or "g"
    return 1.0 if unit == "g" else 1.0 / G


def _finish(cols: list[np.ndarray], scales: list[float], name: str) -> np.ndarray:
    """Three equal-length numeric columns -> float32 (n, 3) in g, finite."""
    n = {c.shape[0] for c in cols}
    if len(n) != 1:
        raise InputError(f"the three axes hold different numbers of samples {sorted(n)}", name)
    for c in cols:
        if c.dtype.kind not in "fiu":
            raise InputError(f"an axis holds {c.dtype} values, not numbers", name)
    sig = np.empty((cols[0].shape[0], 3), dtype=np.float32)
    for j, (c, s) in enumerate(zip(cols, scales, strict=True)):
        # Scale in float64, round once to float32: g stays bit-identical, m/s2 within 1 ulp.
        sig[:, j] = c if s == 1.0 else np.asarray(c, dtype=np.float64) * s
    if sig.shape[0] < 2:
        raise InputError(f"{sig.shape[0]} sample(s): need at least 2", name)
    finite = np.isfinite(sig)
    if not finite.all():
        r, c = np.argwhere(~finite)[0]
        raise InputError(f"{CHANNELS[c]} is {sig[r, c]} (NaN or inf)", name, int(r) + 1)
    return sig


# ---- the readers ---------------------------------------------------------------------


def _names(found: list[str]) -> str:
    shown = ", ".join(found[:8]) + (", ..." if len(found) > 8 else "")
    return excerpt(shown, 100)


def _missing(channel: str, found: list[str], name: str) -> InputError:
    if not found:
        return InputError(f"no channel {excerpt(channel)}: the file holds no channels", name)
    return InputError(
        f"no channel {excerpt(channel)} (found {_names(found)}); name the axes with "
        "brakedist import --columns t,x,y,z",
        name,
    )


def read_mdf(data: bytes, name: str, columns: ChannelMap, units: str | None):
    """An MDF (3 or 4) recording. See :func:`read_recording`."""
    asammdf = _library("asammdf", "MDF4")
    blockscan.scan_mdf(data, name)  # bounded: asammdf itself follows links without a bound
    with _quiet("asammdf"):
        return _read_mdf(asammdf, data, name, columns, units)


def _read_mdf(asammdf: Any, data: bytes, name: str, columns: ChannelMap, units: str | None):
    failure = None
    try:
        mdf = asammdf.MDF(io.BytesIO(data))
    except Exception as err:  # noqa: BLE001 - any parse failure means "not an MDF file"
        failure = type(err).__name__
    if failure is not None:
        # Raised outside the except block: as the exception's context, the library's
        # traceback would keep its half-built objects alive past _quiet. Named by suffix,
        # not "MDF": a line must not echo what a hostile header says.
        raise InputError(f"not a readable .mf4/.mdf recording ({failure})", name)
    try:
        found = list(mdf.channels_db)
        cols, scales, clock = [], [], None
        for ch in columns.axes:
            if ch not in mdf.channels_db:
                raise _missing(ch, found, name)
            group, index = mdf.channels_db[ch][0]  # the first occurrence, in group order
            s = mdf.get(ch, group, index)
            t = np.asarray(s.timestamps, dtype=np.float64)
            if clock is None:
                clock = t
            elif t.shape != clock.shape or not np.array_equal(t, clock):
                raise InputError(
                    f"channel {excerpt(ch)} has another clock than {columns.axes[0]}: record "
                    "the three axes on one raster",
                    name,
                )
            cols.append(np.asarray(s.samples))
            scales.append(_scale(s.unit or None, units, ch, name))
    finally:
        mdf.close()
    sig = _finish(cols, scales, name)
    if clock is None or clock.shape[0] < 2 or not np.isfinite(clock).all():
        raise InputError("unknown sample rate: the master channel holds no usable clock", name)
    return sig, rate_from_clock(clock, name)


def read_tdms(data: bytes, name: str, columns: ChannelMap, units: str | None):
    """A TDMS (LabVIEW) recording. See :func:`read_recording`."""
    nptdms = _library("nptdms", "TDMS")
    blockscan.scan_tdms(data, name)  # bounded: npTDMS allocates for the counts it reads
    with _quiet("nptdms"):
        return _read_tdms(nptdms, data, name, columns, units)


def _read_tdms(nptdms: Any, data: bytes, name: str, columns: ChannelMap, units: str | None):
    try:
        f = nptdms.TdmsFile.read(io.BytesIO(data))
        channels = {}
        for g in f.groups():
            for c in g.channels():
                channels.setdefault(c.name, c)  # the first group that holds the name
    except Exception as err:  # noqa: BLE001 - any parse failure means "not a TDMS file"
        raise InputError(f"not a readable .tdms recording ({type(err).__name__})", name) from None
    found = list(channels)
    cols, scales, steps = [], [], set()
    for ch in columns.axes:
        if ch not in channels:
            raise _missing(ch, found, name)
        c = channels[ch]
        cols.append(np.asarray(c[:]))
        scales.append(_scale(c.properties.get("unit_string"), units, ch, name))
        steps.add(c.properties.get("wf_increment"))
    sig = _finish(cols, scales, name)
    if columns.time is not None:
        if columns.time not in channels:
            raise _missing(columns.time, found, name)
        t = np.asarray(channels[columns.time][:], dtype=np.float64)
        if t.shape[0] != sig.shape[0] or not np.isfinite(t).all():
            raise InputError(f"time channel {excerpt(columns.time)} does not fit the axes", name)
        return sig, rate_from_clock(t, name)
    if len(steps) != 1:
        raise InputError("the three axes have different wf_increment (sample steps)", name)
    dt = steps.pop()
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise InputError(
            "unknown sample rate: the axes have no wf_increment; name a time channel with "
            "brakedist import --columns t,x,y,z",
            name,
        )
    fs = 1.0 / float(dt)
    # wf_increment is a float64 step: 1/25000 reads back as 24999.999999999996 Hz.
    return sig, float(round(fs)) if abs(fs - round(fs)) <= 1e-6 * fs else fs


def read_wav(data: bytes, name: str, columns: ChannelMap, units: str | None):
    """A WAV recording: three float channels in axis order. See :func:`read_recording`."""
    sf = _library("soundfile", "WAV")
    try:
        info = sf.info(io.BytesIO(data))
    except Exception as err:  # noqa: BLE001 - any parse failure means "not a WAV file"
        raise InputError(f"not a readable .wav recording ({type(err).__name__})", name) from None
    # The header decides before any sample is decoded (100 MB of 8-bit PCM would decode
    # to 800 MB of float64 only to be refused).
    if info.subtype not in ("FLOAT", "DOUBLE"):
        raise InputError(
            f"WAV samples are {excerpt(info.subtype, 20)}: integer PCM has no physical scale; "
            "store the axes as 32- or 64-bit float in g",
            name,
        )
    if info.channels != 3:
        raise InputError(f"WAV has {info.channels} channel(s): need 3 (ax, ay, az in order)", name)
    try:
        dtype = "float32" if info.subtype == "FLOAT" else "float64"
        x, fs = sf.read(io.BytesIO(data), dtype=dtype, always_2d=True)
    except Exception as err:  # noqa: BLE001 - a damaged body after a readable header
        raise InputError(f"not a readable .wav recording ({type(err).__name__})", name) from None
    if x.shape[1] != 3:
        raise InputError(f"WAV has {x.shape[1]} channel(s): need 3 (ax, ay, az in order)", name)
    scale = _scale(None, units, "WAV", name)
    sig = _finish([x[:, j] for j in range(3)], [scale] * 3, name)
    if not fs > 0:
        raise InputError("unknown sample rate: the WAV header says 0 Hz", name)
    return sig, float(fs)


def read_mapped_csv(data: bytes, name: str, columns: ChannelMap, units: str | None):
    """A CSV with any header: the clock and the axes by column name.

    Args:
        data: the file's bytes.
        name: how to name the file in errors.
        columns: the time column (required) and the axis columns.
        units: ``g``, ``m/s2`` or None (g).

    Returns:
        ``(signal, fs)`` as :func:`read_recording`.

    Raises:
        InputError: a missing column, text in numbers, no time column, a bad clock.
    """
    if columns.time is None:
        raise InputError("unknown sample rate: name the CSV's time column (--columns t,x,y,z)")
    want = [columns.time, *columns.axes]
    try:
        table = pacsv.read_csv(
            pa.py_buffer(data),
            read_options=pacsv.ReadOptions(use_threads=False),
            convert_options=pacsv.ConvertOptions(
                include_columns=want, column_types={c: pa.float64() for c in want}
            ),
        )
    except (pa.ArrowInvalid, pa.ArrowKeyError, KeyError) as err:
        text = str(err)
        for c in want:
            if f"'{c}'" in text or f'"{c}"' in text:
                raise _missing(c, [], name) from None
        raise InputError(f"unreadable CSV ({excerpt(text.splitlines()[0], 100)})", name) from None
    cols = [table.column(c).to_numpy() for c in want]
    scale = 1.0 if units in (None, "g") else 1.0 / G
    sig = _finish(cols[1:], [scale] * 3, name)
    t = cols[0]
    if not np.isfinite(t).all():
        raise InputError("time column holds NaN or inf", name)
    return sig, rate_from_clock(t, name)


_READERS = {"mdf": read_mdf, "tdms": read_tdms, "wav": read_wav}


def read_recording(
    data: bytes, name: str, *, columns: ChannelMap | None = None, units: str | None = None
) -> tuple[np.ndarray, float]:
    """Read a recording (MDF4, TDMS, WAV) by its file name's suffix.

    Args:
        data: the file's bytes (the caller bounds their size).
        name: the file name (its suffix picks the reader), used in errors.
        columns: the axis (and time) channel names; None: ``ax_g, ay_g, az_g``.
        units: ``"g"`` or ``"m/s2"`` for channels that declare none (WAV never does);
            None means g.

    Returns:
        ``(signal, fs)``: C-contiguous float32 (n, 3) in g, and the rate in Hz.

    Raises:
        InputError: not that format, a missing channel, a unit that is not an
            acceleration, an unknown or non-uniform clock, NaN samples, or the format's
            library not installed.
    """
    kind = RECORDING_SUFFIXES.get(PurePosixPath(str(name).lower()).suffix)
    if kind is None:
        raise InputError("not a recording (.mf4, .mdf, .tdms or .wav)", name)
    return _READERS[kind](bytes(data), name, columns or ChannelMap(), parse_units(units))
