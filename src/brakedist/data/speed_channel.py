"""A recording's speed channel (CAN or wheel speed in MDF4), kept beside the accelerometer.

An MDF4 recording may carry the vehicle's speed, typically from the CAN bus at 10-100 Hz.
:func:`find_speed_channel` picks it by name (case-insensitive, one of
:data:`SPEED_NAMES`) or by the name the user gives (``brakedist import --speed-channel``);
its unit string must be a speed (:data:`SPEED_UNITS`: km/h, m/s, mph). :func:`speed_on_clock`
puts it on the accelerometer's sample times by linear interpolation, only inside the
channel's own time span (NaN outside: nothing is extrapolated), and
:func:`measured_speed_mph` is its median over a session's valid span, the value
``brakedist import`` writes to ``data_entry.csv``'s optional ``measured_speed_mph`` column.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from brakedist.data import formats
from brakedist.errors import InputError, excerpt
from brakedist.units import MPH

#: Channel names taken as the vehicle's speed without options, compared case-insensitively,
#: first match in this order. Anything else is named with ``--speed-channel``.
SPEED_NAMES = ("vehicle_speed", "veh_speed", "v_vehicle", "speed", "speed_kmh", "wheel_speed")

#: Unit strings of a speed channel (lower case, spaces removed) -> m/s per unit.
SPEED_UNITS = {
    "km/h": 1 / 3.6,
    "kmh": 1 / 3.6,
    "kph": 1 / 3.6,
    "km/hr": 1 / 3.6,
    "m/s": 1.0,
    "mps": 1.0,
    "mph": MPH,
    "mi/h": MPH,
}


def speed_scale(unit: Any, channel: str, name: str) -> float:
    """m/s per unit of a speed channel's unit string.

    Args:
        unit: the channel's unit as the file declares it (None or blank: none).
        channel: the channel's name, for the error.
        name: the file, for the error.

    Raises:
        InputError: no unit, or one that is not km/h, m/s or mph.
    """
    text = "" if unit is None else str(unit).strip()
    key = text.lower().replace(" ", "")
    if key not in SPEED_UNITS:
        said = f"is in {excerpt(text)}" if text else "declares no unit"
        raise InputError(f"speed channel {excerpt(channel)} {said}: need km/h, m/s or mph", name)
    return SPEED_UNITS[key]


def find_speed_channel(names: list[str], requested: str | None, name: str) -> str | None:
    """The speed channel among a file's channel names.

    Args:
        names: the file's channel names.
        requested: the name given with ``--speed-channel`` (exact, then case-insensitive);
            None: the first of :data:`SPEED_NAMES` present, case-insensitively.
        name: the file, for the error.

    Returns:
        The channel's name as the file spells it, or None (none requested, none found).

    Raises:
        InputError: a requested channel that the file does not hold.
    """
    by_lower: dict[str, str] = {}
    for n in names:
        by_lower.setdefault(str(n).lower(), n)
    if requested is not None:
        if requested in names:
            return requested
        if requested.lower() in by_lower:
            return by_lower[requested.lower()]
        raise InputError(f"no speed channel {excerpt(requested)} (--speed-channel)", name)
    for cand in SPEED_NAMES:
        if cand in by_lower:
            return by_lower[cand]
    return None


def speed_on_clock(t_speed: np.ndarray, v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """A speed channel linearly interpolated onto sample times ``t``, NaN outside its span.

    Args:
        t_speed: the channel's times, s, increasing.
        v: its values (any unit; the result is in the same one).
        t: the times to put it on, s.

    Returns:
        float64 array like ``t``: ``np.interp`` inside ``[t_speed[0], t_speed[-1]]``,
        NaN before and after (a speed is not extrapolated).
    """
    t = np.asarray(t, dtype=np.float64)
    out = np.interp(t, t_speed, v)
    out[(t < t_speed[0]) | (t > t_speed[-1])] = np.nan
    return out


def measured_speed_mph(
    data: bytes,
    name: str,
    start: int,
    stop: int,
    *,
    axis: str = "ax_g",
    channel: str | None = None,
) -> float | None:
    """The median speed over a session's valid span, from an MDF4 recording's speed channel.

    Args:
        data: the recording's bytes (already read by the accelerometer reader, so a valid MDF).
        name: the file, for errors.
        start: first row of the valid span (0-based, at the recording's own rate).
        stop: one past its last row.
        axis: an accelerometer channel whose master (time) channel is the samples' clock.
        channel: the speed channel's name (``--speed-channel``); None: by :data:`SPEED_NAMES`.

    Returns:
        The median in mph, or None where no channel was asked for and none is found.

    Raises:
        InputError: a named channel that is absent; a unit that is not a speed; times that
            do not increase; NaN speeds; a channel that covers none of the valid span; a
            median that is not positive.
    """
    asammdf = formats._library("asammdf", "MDF4")
    with formats._quiet("asammdf"):
        mdf = asammdf.MDF(io.BytesIO(data))
        try:
            found = find_speed_channel(list(mdf.channels_db), channel, name)
            if found is None:
                return None
            clock = np.asarray(mdf.get_master(mdf.channels_db[axis][0][0]), dtype=np.float64)
            s = mdf.get(found, *mdf.channels_db[found][0])
            ts = np.asarray(s.timestamps, dtype=np.float64)
            raw = np.asarray(s.samples)
            unit = s.unit
        finally:
            mdf.close()
    scale = speed_scale(unit or None, found, name)
    if raw.dtype.kind not in "fiu" or raw.shape != ts.shape or ts.shape[0] < 2:
        raise InputError(f"speed channel {excerpt(found)} holds no usable samples", name)
    v = np.asarray(raw, dtype=np.float64) * scale
    if not (np.isfinite(v).all() and np.isfinite(ts).all()):
        raise InputError(f"speed channel {excerpt(found)} holds NaN or inf", name)
    if not (np.diff(ts) > 0).all():
        raise InputError(f"speed channel {excerpt(found)}: its times do not increase", name)
    span = speed_on_clock(ts, v, clock[start:stop])
    if np.isnan(span).all():
        raise InputError(
            f"speed channel {excerpt(found)} ({ts[0]:.3f}-{ts[-1]:.3f} s) covers none of the "
            "valid span",
            name,
        )
    mph = float(np.nanmedian(span)) / MPH
    if not mph > 0:
        raise InputError(
            f"speed channel {excerpt(found)} reads {mph:.3g} mph over the valid span "
            "(must be positive)",
            name,
        )
    return mph
