"""Prediction on a session file (CSV, MDF4, TDMS or WAV) with any model file.

A thin caller of :mod:`brakedist.deploy.runtime`, which owns the window cutting, so a run
folder, a checkpoint, an exported ``MODEL.onnx`` and an ordertrack ``model.npz`` give the
same JSON.
"""

from __future__ import annotations

from pathlib import Path

from brakedist.deploy.runtime import load_predictor, predict_file
from brakedist.errors import InputError
from brakedist.units import MPH


def predict_session(
    run: str | Path,
    csv: str | Path,
    *,
    start: int | None = None,
    stop: int | None = None,
    surface: str | None = None,
    speed_mph: float | None = None,
) -> dict:
    """Predict each window (hop L/2) of ``[start, stop)`` of a session CSV.

    Args:
        run: run folder or checkpoint file (torch), ``MODEL.onnx`` with its sidecar (ONNX
            Runtime, no torch), or an ordertrack ``model.npz``.
        csv: session CSV in the contract's format, or a recording (``.mf4``, ``.mdf``,
            ``.tdms``, ``.wav``; see :mod:`brakedist.data.formats`).
        start: first row (0-based; default 0).
        stop: one past the last row (default: the end).
        surface: the test surface when the user knows it: its own conformal interval
            (default: the wider of the surfaces' intervals).
        speed_mph: a measured speed of the session (a CAN or wheel speed), mph: an
            ordertrack model fitted with a speed channel then predicts as ordertrack+speed.

    Returns:
        ``{"file", "window_length", "sample_rate", "windows": [{"start", "prediction_ft"}],
        "median_ft"}``.

    Raises:
        InputError: a model file that is not a brakedist model (or holds code: it is
            refused unrun), a session CSV that breaks the contract, a span outside the file
            or shorter than one window, a sample rate other than the model's.
    """
    # The model file and the input are checked before the network is built: bad input
    # fails in about a second, without importing Lightning.
    pred = load_predictor(run)
    if speed_mph is not None:
        use_measured_speed(pred, speed_mph, run)
    return predict_file(pred, csv, start=start, stop=stop, surface=surface)


def use_measured_speed(pred, speed_mph: float, model: str | Path) -> None:
    """Have a predictor fuse a measured speed (``ordertrack+speed``), or say in one line that
    it cannot.

    Args:
        pred: a :func:`~brakedist.deploy.runtime.load_predictor` predictor.
        speed_mph: the measured speed, mph.
        model: the model file, for the message.
    """
    try:
        pred.use_measured_speed(float(speed_mph) * MPH)
    except InputError as err:
        raise InputError(err.message, file=model) from None
