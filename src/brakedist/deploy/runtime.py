"""Load a trained model for prediction, and predict the windows of a session file.

Three kinds of model file, one :class:`Predictor` interface:

- ``MODEL.onnx`` with its sidecar ``MODEL.json`` (written by ``brakedist export``): ONNX
  Runtime only. This is the deployment path: it needs numpy and onnxruntime (the
  ``runtime`` extra), never torch or Lightning.
- a run folder or a ``.ckpt``: the training path, through torch (imported lazily inside
  :class:`TorchPredictor`, so that importing this module costs no torch).
- an ``ordertrack`` ``model.npz`` (NumPy/SciPy, no export needed).

Either way ``calibration`` is the run's conformal calibration (``RUN/calibration.json``, or
the sidecar's ``"calibration"`` key), or None.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from brakedist import __version__
from brakedist.data.contract import PAPER_LENGTH
from brakedist.deploy import guards
from brakedist.deploy.conformal import annotate
from brakedist.errors import InputError, excerpt

#: Axes of a window, in the order the models read them.
AXES = ["ax_g", "ay_g", "az_g"]
#: Sidecar format tag (bumped when a reader could misread an older file).
SIDECAR_FORMAT = "brakedist-onnx-1"
#: Windows cut from a file at a time (bounds the copy of a long file's windows).
BATCH = 256
#: Windows per ONNX Runtime call. Small calls keep a window's activations in cache: resnet1d
#: (exported with its conv stacks in 2D, BN folded) ran at 74 % of a one-core sgemm in calls
#: of 4 windows, 50 % as one call of 256 (benchmarks/bench_inference.py measures both).
ORT_CHUNK = 4


class Predictor(Protocol):
    """What every loaded model offers (see the module docstring).

    Attributes:
        contract: the input contract: ``sample_rate``, ``window_length``, ``axes``, ``units``,
            ``label_unit``, ``model``, ``data_sha256`` (None where unknown), ``version``.
        calibration: the conformal calibration, or None.
    """

    contract: dict
    calibration: dict | None

    def predict(self, x: np.ndarray) -> np.ndarray:
        """``(n, 3, L)`` float32 windows in g -> ``(n,)`` float64 distances in ft."""
        ...


def _check_windows(x: np.ndarray, length: int) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim != 3 or x.shape[1] != 3:
        raise InputError(f"windows must have shape (n, 3, L), got {x.shape}")
    if x.shape[2] != length:
        raise InputError(f"this model was trained on windows of {length} samples, got {x.shape[2]}")
    return np.ascontiguousarray(x, dtype=np.float32)


def _read_json(path: Path, what: str) -> dict:
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise InputError(f"unreadable {what} ({excerpt(str(err), 80)})", file=path) from None
    if not isinstance(obj, dict):
        raise InputError(f"{what} is not a JSON object", file=path)
    return obj


def _calibration_of(folder: Path) -> dict | None:
    path = folder / "calibration.json"
    return _read_json(path, "calibration") if path.is_file() else None


def _check_contract(c: Any, path: Path) -> dict:
    """The sidecar's contract with the types the readers assume, else one line."""
    ok = (
        isinstance(c, dict)
        and isinstance(c.get("sample_rate"), int | float)
        and math.isfinite(c["sample_rate"])
        and c["sample_rate"] > 0
        and isinstance(c.get("window_length"), int)
        and c["window_length"] > 0
        and c.get("axes") == AXES
        and c.get("units") == "g"
        and c.get("label_unit") == "ft"
    )
    if not ok:
        raise InputError(
            "sidecar's input contract is missing or not one brakedist reads", file=path
        )
    return c


def ort_session(path: str | os.PathLike | bytes, threads: int | None = None):
    """An ONNX Runtime CPU session with the settings the benchmarks found best.

    Args:
        path: the ``.onnx`` file (or its bytes).
        threads: intra-op threads (None: ONNX Runtime's default, one per core).

    Returns:
        ``onnxruntime.InferenceSession``.
    """
    try:
        import onnxruntime as ort
    except ModuleNotFoundError:
        raise InputError("onnxruntime is not installed: pip install 'brakedist[runtime]'") from None
    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.log_severity_level = 3  # errors only: no fusion notes on stderr
    if threads is not None:
        so.intra_op_num_threads = int(threads)
        so.inter_op_num_threads = 1
    src = path if isinstance(path, bytes) else str(path)
    return ort.InferenceSession(src, so, providers=["CPUExecutionProvider"])


class OnnxPredictor:
    """An exported model under ONNX Runtime (no torch).

    Args:
        path: ``MODEL.onnx``; its sidecar ``MODEL.json`` must lie beside it.
        threads: intra-op threads (None: ONNX Runtime's default).
        chunk: windows per ONNX Runtime call.

    Raises:
        InputError: no sidecar, a sidecar of another format, or a file ONNX Runtime
            cannot read.
    """

    def __init__(self, path: str | os.PathLike, threads: int | None = None, chunk: int = ORT_CHUNK):
        path = Path(path)
        if not path.is_file():
            raise InputError("model file not found", file=path)
        side = path.with_suffix(".json")
        if not side.is_file():
            raise InputError(
                f"no sidecar {side.name} beside the model (brakedist export writes it)", file=path
            )
        self.sidecar = _read_json(side, "sidecar")
        if self.sidecar.get("format") != SIDECAR_FORMAT:
            raise InputError(f"sidecar is not a {SIDECAR_FORMAT} file", file=side)
        self.contract = _check_contract(self.sidecar.get("contract"), side)
        cal = self.sidecar.get("calibration")
        self.calibration = cal if isinstance(cal, dict) else None
        self.path = path
        try:
            self.session = ort_session(path, threads)
        except InputError:
            raise
        except Exception as err:  # noqa: BLE001 - ORT raises its own untyped errors
            raise InputError(
                f"not a model ONNX Runtime reads ({excerpt(str(err), 80)})", file=path
            ) from None
        self._input = self.session.get_inputs()[0].name
        self.chunk = max(1, int(chunk))

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Distances (ft) of raw windows.

        Args:
            x: ``(n, 3, L)`` windows in g.

        Returns:
            ``(n,)`` float64.
        """
        x = _check_windows(x, self.contract["window_length"])
        out = np.empty(len(x), dtype=np.float64)
        for i in range(0, len(x), self.chunk):
            out[i : i + self.chunk] = self.session.run(None, {self._input: x[i : i + self.chunk]})[
                0
            ]
        return out


class TorchPredictor:
    """A trained run (or checkpoint) under torch: the training path.

    The checkpoint is read (weights-only) and checked at once; the network is built on the
    first :meth:`predict`, so bad input fails before Lightning is imported.

    Args:
        path: run folder or ``.ckpt``.
    """

    def __init__(self, path: str | os.PathLike):
        # torch is imported here, not at module level: the ONNX path must run without it.
        from brakedist.modelfile import META_KEY, read_model_file

        path = Path(path)
        if path.is_file() and path.suffix == ".ckpt" and not (path.parent / "run.json").is_file():
            ckpt_path = path
        else:
            from brakedist.experiments.runs import load_run

            _, ckpt_path = load_run(path)
        self.ckpt_path = ckpt_path
        self._ckpt = read_model_file(ckpt_path)
        meta = self._ckpt[META_KEY]
        c = meta["contract"]
        self.contract = {
            "sample_rate": float(c["sample_rate"]),
            "window_length": int(c["window_length"]),
            "axes": list(c.get("channels", AXES)),
            "units": c.get("units", "g"),
            "label_unit": "ft",
            "model": meta["model"],
            "data_sha256": None,  # known once exported (the export reads the data set)
            "version": __version__,
        }
        self.calibration = _calibration_of(ckpt_path.parent)
        self._module = None

    @property
    def module(self):
        """The ``BrakeRegressor`` in eval mode (built on first use)."""
        if self._module is None:
            from brakedist.train.checkpoint import load_checkpoint

            self._module, _ = load_checkpoint(self.ckpt_path, self._ckpt)
            self._ckpt = None  # the weights now live in the module
        return self._module

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Distances (ft) of raw windows.

        Args:
            x: ``(n, 3, L)`` windows in g.

        Returns:
            ``(n,)`` float64.
        """
        from brakedist.train.checkpoint import predict

        x = _check_windows(x, self.contract["window_length"])
        return predict(self.module, x, batch_size=BATCH).astype(np.float64)


class OrderTrackPredictor:
    """The ``ordertrack`` model (``model.npz``, NumPy/SciPy: nothing to export).

    Args:
        path: the ``.npz`` file.
        window_length: window the predictions are made on (the project's contract).
    """

    def __init__(self, path: str | os.PathLike, window_length: int = PAPER_LENGTH):
        from brakedist.models.ordertrack import OrderTracker

        path = Path(path)
        self.tracker = OrderTracker.load(path)
        self.contract = {
            "sample_rate": float(self.tracker.sample_rate),
            "window_length": int(window_length),
            "axes": list(AXES),
            "units": "g",
            "label_unit": "ft",
            "model": "ordertrack",
            "data_sha256": None,
            "version": __version__,
        }
        self.calibration = _calibration_of(path.parent)

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Distances (ft) of raw windows.

        Args:
            x: ``(n, 3, L)`` windows in g.

        Returns:
            ``(n,)`` float64.
        """
        return self.predict_flagged(x)[0]

    def predict_flagged(self, x: np.ndarray) -> tuple[np.ndarray, list[list[str]]]:
        """Distances (ft) and the tracker's own flags for each window.

        ``ood_tones``: the window's rolling tones are unlike the learned ones (a weak
        template match, or a fine speed at its search's edge: another tyre, say), so the
        speed is the coarse one and no interval is given; ``fallback``: the coarse speed is
        used (for an ``ood_tones`` window, or on a surface whose tones were too weak to
        track in training).

        Args:
            x: ``(n, 3, L)`` windows in g.
        """
        x = _check_windows(x, self.contract["window_length"])
        det = self.tracker.predict_details(x)
        flags = [
            [f for f, on in (("fallback", fb), ("ood_tones", od)) if on]
            for fb, od in zip(det["fallback"].tolist(), det["ood"].tolist(), strict=True)
        ]
        return np.asarray(det["distance_ft"], dtype=np.float64), flags


def predict_with_flags(pred: Predictor, x: np.ndarray) -> tuple[np.ndarray, list[list[str]]]:
    """Predictions and the model's own flags per window (none for a network).

    Args:
        pred: a loaded model.
        x: ``(n, 3, L)`` windows in g.
    """
    flagged = getattr(pred, "predict_flagged", None)
    if flagged is not None:
        return flagged(x)
    return np.asarray(pred.predict(x), dtype=np.float64), [[] for _ in range(len(x))]


def load_predictor(path: str | os.PathLike, *, threads: int | None = None) -> Predictor:
    """Load any brakedist model file for prediction.

    Args:
        path: ``MODEL.onnx`` (ONNX Runtime), an ordertrack ``.npz``, or a run folder or
            ``.ckpt`` (torch).
        threads: intra-op threads for ONNX Runtime (None: its default).

    Returns:
        A :class:`Predictor`.

    Raises:
        InputError: a missing or unreadable model file; a RUN path where torch is not
            installed.
    """
    path = Path(path)
    if path.suffix == ".onnx":
        return OnnxPredictor(path, threads=threads)
    if path.suffix == ".npz":
        return OrderTrackPredictor(path)
    if path.is_dir() and (path / "model.npz").is_file() and not (path / "run.json").is_file():
        return OrderTrackPredictor(path / "model.npz")
    try:
        import torch  # noqa: F401 - only to say in one line which extra is missing
    except ModuleNotFoundError:
        raise InputError(
            "a run folder or checkpoint needs torch: pip install 'brakedist[train]', "
            "or export it (brakedist export RUN) and predict with the .onnx file",
            file=path,
        ) from None
    return TorchPredictor(path)


def predict_file(
    pred: Predictor,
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
        ``flags`` and ``interval_ft`` (``{"80": [lo, hi], ...}``, None when withheld or
        uncalibrated) come from :func:`brakedist.deploy.conformal.annotate`.

    Raises:
        InputError: a session file that breaks the contract, a span outside the file or
            shorter than one window, a sample rate far from the model's (a close one is
            resampled and flagged), a NaN.
    """
    from brakedist.data.contract import window_starts
    from brakedist.data.session import read_session

    L = int(pred.contract["window_length"])
    fs = float(pred.contract["sample_rate"])
    sig, rate = read_session(Path(path), str(path))
    n = sig.shape[0]
    a = 0 if start is None else int(start)
    b = n if stop is None else int(stop)
    if not 0 <= a < b <= n:
        raise InputError(f"span [{a}, {b}) is not inside the file's {n} rows", file=path)
    span = sig[a:b]
    if not np.isfinite(span).all():
        row = int(np.flatnonzero(~np.isfinite(span).all(axis=1))[0]) + a + 1
        raise InputError("NaN or infinite sample", file=path, row=row)
    try:  # a close rate (25.6 kS/s) is resampled and flagged; a far one refused
        span, resampled = guards.resample(span, rate, fs)
    except InputError as err:
        raise InputError(err.message, file=path) from None
    rel = window_starts(span.shape[0], L)
    if rel.size == 0:
        raise InputError(
            f"span of {b - a} rows is shorter than one window of {L} samples", file=path
        )
    view = np.lib.stride_tricks.sliding_window_view(span, L, axis=0)  # (n-L+1, 3, L)
    out = np.empty(len(rel), dtype=np.float64)
    notes: list[dict] = []
    # A batch at a time: never all windows copied at once (a long file has thousands).
    for i in range(0, len(rel), BATCH):
        x = np.ascontiguousarray(view[rel[i : i + BATCH]], dtype=np.float32)
        out[i : i + BATCH], own = predict_with_flags(pred, x)
        notes += annotate(x, out[i : i + BATCH], pred.calibration, fs, resampled=resampled,
                          surface=surface, model_flags=own)
    # Starts are rows of the file (at its own rate, when it was resampled).
    file_rows = np.round(rel * (rate / fs)).astype(np.int64) if resampled else rel
    return {
        "file": str(path),
        "window_length": L,
        "sample_rate": fs,
        "windows": [
            {"start": int(s + a), "prediction_ft": float(p), **note}
            for s, p, note in zip(file_rows, out, notes, strict=True)
        ],
        "median_ft": float(np.median(out)),
    }
