"""Prediction on a session file (CSV, MDF4, TDMS or WAV) with a trained run: the deployment path."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from brakedist.data.layout import read_session
from brakedist.data.windows import window_starts
from brakedist.errors import InputError


def predict_session(
    run: str | Path, csv: str | Path, *, start: int | None = None, stop: int | None = None
) -> dict:
    """Predict each window (hop L/2) of ``[start, stop)`` of a session CSV.

    Args:
        run: run folder or checkpoint file.
        csv: session CSV in the contract's format, or a recording (``.mf4``, ``.mdf``,
            ``.tdms``, ``.wav``; see :mod:`brakedist.data.formats`).
        start: first row (0-based; default 0).
        stop: one past the last row (default: the end).

    Returns:
        ``{"file", "window_length", "sample_rate", "windows": [{"start", "prediction_ft"}],
        "median_ft"}``.

    Raises:
        InputError: a model file that is not a brakedist checkpoint (or holds code: it is
            refused unrun), a session CSV that breaks the contract, a span outside the file
            or shorter than one window, a sample rate other than the model's.
    """
    from brakedist.experiments.runs import load_run
    from brakedist.modelfile import read_model_file

    run = Path(run)
    if run.is_file() and run.suffix == ".ckpt" and not (run.parent / "run.json").is_file():
        ckpt_path = run
    else:
        _, ckpt_path = load_run(run)
    # The file and the input are checked before the model is built: bad input fails
    # in about a second, without importing Lightning.
    ckpt = read_model_file(ckpt_path)
    meta = ckpt["brakedist"]
    contract = meta["contract"]
    L = int(contract["window_length"])
    fs = float(contract["sample_rate"])
    sig, rate = read_session(Path(csv), str(csv))
    if abs(rate - fs) > 1e-6 * fs:
        raise InputError(
            f"sampled at {rate:g} Hz; the model was trained at {fs:g} Hz "
            f"(brakedist import --sample-rate {fs:g} resamples a data set)",
            file=csv,
        )
    n = sig.shape[0]
    a = 0 if start is None else int(start)
    b = n if stop is None else int(stop)
    if not 0 <= a < b <= n:
        raise InputError(f"span [{a}, {b}) is not inside the file's {n} rows", file=csv)
    span = sig[a:b]
    if not np.isfinite(span).all():
        row = int(np.flatnonzero(~np.isfinite(span).all(axis=1))[0]) + a + 1
        raise InputError("NaN or infinite sample", file=csv, row=row)
    rel = window_starts(b - a, L)
    if rel.size == 0:
        raise InputError(
            f"span of {b - a} rows is shorter than one window of {L} samples", file=csv
        )
    from brakedist.train.checkpoint import load_checkpoint, predict

    module, _ = load_checkpoint(ckpt_path, ckpt)
    view = np.lib.stride_tricks.sliding_window_view(span, L, axis=0)  # (n-L+1, 3, L)
    pred = predict(module, np.ascontiguousarray(view[rel], dtype=np.float32))
    return {
        "file": str(csv),
        "window_length": L,
        "sample_rate": fs,
        "windows": [
            {"start": int(s + a), "prediction_ft": float(p)} for s, p in zip(rel, pred, strict=True)
        ],
        "median_ft": float(np.median(pred)),
    }
