"""Predicting a whole session file, and the model's own flags, for any loaded predictor.

``load_predictor`` (in :mod:`brakedist.deploy.runtime`) loads a model; this module runs it
over a file's windows, a batch at a time, and attaches the flags and intervals.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from brakedist.data import guards
from brakedist.data.layout import window_starts
from brakedist.deploy.intervals import annotate
from brakedist.errors import InputError

#: Windows cut from a file at a time (bounds the copy of a long file's windows) and the
#: torch predictor's batch.
BATCH = 256


def predict_with_flags(pred: Any, x: np.ndarray) -> tuple[np.ndarray, list[list[str]]]:
    """Predictions and the model's own flags per window (none for a network): the
    predictor's ``predict_flagged`` (:class:`~brakedist.deploy.runtime.Predictor`).

    Args:
        pred: a loaded model.
        x: ``(n, 3, L)`` windows in g.
    """
    return pred.predict_flagged(x)


def _span(sig: np.ndarray, start: int | None, stop: int | None, path) -> tuple:
    """``(a, b, rows a to b of sig)``: a span inside the file, of finite samples only."""
    n = sig.shape[0]
    a = 0 if start is None else int(start)
    b = n if stop is None else int(stop)
    if not 0 <= a < b <= n:
        raise InputError(f"span [{a}, {b}) is not inside the file's {n} rows", file=path)
    span = sig[a:b]
    if not np.isfinite(span).all():
        row = int(np.flatnonzero(~np.isfinite(span).all(axis=1))[0]) + a + 1
        raise InputError("NaN or infinite sample", file=path, row=row)
    return a, b, span


def _predict_windows(
    pred: Any, span: np.ndarray, rel: np.ndarray, resampled: bool, surface: str | None
) -> tuple[np.ndarray, list[dict]]:
    """The prediction and the notes (flags, intervals) of the windows starting at ``rel``;
    a batch at a time: never all windows copied at once (a long file has thousands)."""
    L = pred.contract.window_length
    fs = pred.contract.sample_rate
    c = pred.contract.context_samples  # a tracker with context: the span before
    padded = np.concatenate([np.full((c, 3), np.nan, span.dtype), span]) if c else span
    view = np.lib.stride_tricks.sliding_window_view(padded, c + L, axis=0)  # (n-L+1, 3, c+L)
    out = np.empty(len(rel), dtype=np.float64)
    notes: list[dict] = []
    for i in range(0, len(rel), BATCH):
        xc = np.ascontiguousarray(view[rel[i : i + BATCH]], dtype=np.float32)
        x = xc[..., c:]  # the windows themselves, for the guards
        out[i : i + BATCH], own = predict_with_flags(pred, xc)
        notes += annotate(
            x,
            out[i : i + BATCH],
            pred.calibration,
            fs,
            resampled=resampled,
            surface=surface,
            model_flags=own,
        )
    return out, notes


def predict_file(
    pred: Any,
    path: str | os.PathLike,
    *,
    start: int | None = None,
    stop: int | None = None,
    surface: str | None = None,
) -> dict:
    """Predict each window (hop L/2) of ``[start, stop)`` of a session file.

    Args:
        pred: a loaded model (:func:`load_predictor`).
        path: session CSV in the contract's format, or a recording (``.mf4``, ``.mdf``,
            ``.tdms``, ``.wav``; see :mod:`brakedist.data.formats`).
        start: first row (0-based; default 0).
        stop: one past the last row (default: the end).
        surface: the road surface if known, for the interval (None: the wider of the
            calibrated surfaces').

    Returns:
        ``{"file", "window_length", "sample_rate", "windows": [{"start", "prediction_ft",
        "flags", "interval_ft"}], "median_ft"}``: the same for every kind of model file.
        A prediction that is not finite is None (flagged ``nonfinite_prediction``); the
        median is over the finite ones (None where there are none).
        ``flags`` and ``interval_ft`` (``{"80": [lo, hi], ...}``, None when withheld or
        uncalibrated) come from :func:`brakedist.deploy.intervals.annotate`.

    Raises:
        InputError: a session file that breaks the contract, a span outside the file or
            shorter than one window, a sample rate far from the model's (a close one is
            resampled and flagged), a NaN.
    """
    # The session reader (pyarrow) loads only when a file is predicted.
    from brakedist.data.session import read_session

    L = pred.contract.window_length
    fs = pred.contract.sample_rate
    sig, rate = read_session(Path(path), str(path))
    a, b, span = _span(sig, start, stop, path)
    try:  # a close rate (25.6 kS/s) is resampled and flagged; a far one refused
        span, resampled = guards.resample(span, rate, fs)
    except InputError as err:
        raise InputError(err.message, file=path) from None
    rel = window_starts(span.shape[0], L)
    if rel.size == 0:
        raise InputError(
            f"span of {b - a} rows is shorter than one window of {L} samples", file=path
        )
    out, notes = _predict_windows(pred, span, rel, resampled, surface)
    # Starts are rows of the file (at its own rate, when it was resampled).
    file_rows = np.round(rel * (rate / fs)).astype(np.int64) if resampled else rel
    # A NaN or infinite output is flagged (nonfinite_prediction) and null: JSON has no NaN.
    finite = np.isfinite(out)
    return {
        "file": str(path),
        "window_length": L,
        "sample_rate": fs,
        "windows": [
            {"start": int(s + a), "prediction_ft": float(p) if ok else None, **note}
            for s, p, ok, note in zip(file_rows, out, finite, notes, strict=True)
        ],
        "median_ft": float(np.median(out[finite])) if finite.any() else None,
    }
