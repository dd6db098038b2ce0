"""Resampling a session to the model's rate (``scipy.signal.resample_poly``).

The ratio of the two rates must be a ratio of small whole numbers (within 1 ppm): a
polyphase filter's length grows with its terms, and a rate that is no such ratio away is
refused rather than approximated.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from brakedist.errors import InputError

#: Largest terms of the rational resampling ratio (filter length grows with them).
MAX_RATIO_TERM = 1000


def resample(sig: np.ndarray, fs_from: float, fs_to: float, name: str = "") -> np.ndarray:
    """Resample a session to another rate with ``scipy.signal.resample_poly``.

    Args:
        sig: (n, 3) samples.
        fs_from: its rate, Hz.
        fs_to: the target rate, Hz.
        name: the file, for errors.

    Returns:
        float32 (m, 3), ``m = ceil(n * up / down)``; ``sig`` itself (as float32) when the
        rates are equal.

    Raises:
        InputError: no ratio of whole numbers up to ``MAX_RATIO_TERM`` within 1 ppm.
    """
    up, down = resample_ratio(fs_from, fs_to, name)
    if up == down:
        return np.ascontiguousarray(sig, dtype=np.float32)
    # scipy.signal costs ~0.7 s to import; the data layer imports this module on every
    # load, and only a conversion at another rate needs it.
    from scipy.signal import resample_poly

    out = resample_poly(np.asarray(sig, dtype=np.float64), up, down, axis=0)
    return np.ascontiguousarray(out, dtype=np.float32)


def resample_ratio(fs_from: float, fs_to: float, name: str = "") -> tuple[int, int]:
    """``(up, down)`` with ``fs_from * up / down == fs_to`` within 1 ppm.

    Args:
        fs_from: the recording's rate, Hz.
        fs_to: the target rate, Hz.
        name: the file, for errors.

    Returns:
        The two whole-number factors (``(1, 1)`` for equal rates).

    Raises:
        InputError: a rate that is not positive, or no close ratio of small terms.
    """
    if not (fs_from > 0 and fs_to > 0 and math.isfinite(fs_from) and math.isfinite(fs_to)):
        raise InputError(f"cannot resample {fs_from:g} Hz to {fs_to:g} Hz", name)
    r = Fraction(fs_to / fs_from).limit_denominator(MAX_RATIO_TERM)
    if abs(float(r) * fs_from - fs_to) > 1e-6 * fs_to or r.numerator > MAX_RATIO_TERM:
        raise InputError(
            f"{fs_from:g} Hz is no ratio of whole numbers up to {MAX_RATIO_TERM} away from "
            f"{fs_to:g} Hz; resample the recording first",
            name,
        )
    return r.numerator, r.denominator
