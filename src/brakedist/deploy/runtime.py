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

import dataclasses
import json
import os
import re
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from brakedist.data import guards

# predict_file and predict_with_flags live in deploy.files; this module is their documented
# place (``from brakedist.deploy.runtime import load_predictor, predict_file``).
from brakedist.deploy.files import BATCH, predict_file, predict_with_flags
from brakedist.deploy.input_contract import AXES, InputContract
from brakedist.errors import InputError, excerpt
from brakedist.runfolder import RunFolder
from brakedist.stats.conformal import Calibration

__all__ = [
    "AXES",
    "BATCH",
    "InputContract",
    "OnnxPredictor",
    "OrderTrackPredictor",
    "Predictor",
    "TorchPredictor",
    "WindowOnly",
    "load_predictor",
    "ort_session",
    "predict_file",
    "predict_with_flags",
]

#: Sidecar format tag (bumped when a reader could misread an older file).
SIDECAR_FORMAT = "brakedist-onnx-1"
#: Windows per ONNX Runtime call: small calls keep a window's activations in cache (the
#: measurement: docs/deployment.md, "Inference speed").
ORT_CHUNK = 4


class Predictor(Protocol):
    """What every loaded model offers (see the module docstring): the consumers (``predict``,
    ``stream``, the intervals) call these and never ask which kind of model they hold.

    Attributes:
        contract: the input contract (:class:`~brakedist.deploy.input_contract.InputContract`,
            frozen): ``sample_rate``, ``window_length``, ``axes``, ``units``, ``label_unit``,
            ``model``, ``data_sha256`` (None where unknown), ``version``, and
            ``context_samples`` (a tracker with context; 0 for every other model). Built at
            load; a change (a measured speed) replaces it, never edits it.
        calibration: the conformal calibration, or None.
    """

    contract: InputContract
    calibration: dict | None

    def predict(self, x: np.ndarray) -> np.ndarray:
        """``(n, 3, L)`` float32 windows in g -> ``(n,)`` float64 distances in ft."""
        ...

    def predict_flagged(self, x: np.ndarray) -> tuple[np.ndarray, list[list[str]]]:
        """Distances and the model's own flags per window (a network has none)."""
        ...

    def watch_vehicle(self, hop: int | None) -> Any:
        """Start the vehicle check over the windows predicted from now on, ``hop`` samples
        apart (None: stop it); returns its monitor, or None where the model has no check."""
        ...

    def use_measured_speed(self, speed_mps: float) -> None:
        """Fuse a measured speed into every prediction (``ordertrack+speed``).

        Raises:
            InputError: a model that takes no measured speed.
        """
        ...


class WindowOnly:
    """The :class:`Predictor` parts a network has nothing for: no flags of its own, no
    vehicle check, no measured speed (it reads the window only). A predictor of one's own
    (a stand-in, another runtime) derives from it and writes ``predict``."""

    contract: InputContract

    def predict(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - each subclass's
        raise NotImplementedError

    def predict_flagged(self, x: np.ndarray) -> tuple[np.ndarray, list[list[str]]]:
        """The distances, and no flag of the model's own per window."""
        return np.asarray(self.predict(x), dtype=np.float64), [[] for _ in range(len(x))]

    def watch_vehicle(self, hop: int | None) -> None:
        """A network has no vehicle check: nothing to start."""
        return None

    def use_measured_speed(self, speed_mps: float) -> None:
        raise InputError(
            "--speed-mph needs an ordertrack model fitted with a speed channel; "
            "this model reads the window only"
        )


def _check_windows(x: np.ndarray, length: int, allow_nan: int = 0) -> np.ndarray:
    """The windows as float32, checked: ``(n, 3, length)``; with ``allow_nan`` (a context's
    samples), NaN is allowed only there, as a context the signal did not hold."""
    x = np.asarray(x)
    if x.ndim != 3 or x.shape[1] != 3:
        raise InputError(f"windows must have shape (n, 3, L), got {x.shape}")
    if x.shape[2] != length:
        what = (
            f"{allow_nan} context samples and {length - allow_nan} ({length})"
            if allow_nan
            else length
        )
        raise InputError(f"this model reads windows of {what} samples, got {x.shape[2]}")
    x = np.ascontiguousarray(x, dtype=np.float32)
    if allow_nan and np.isnan(x[..., allow_nan:]).any():
        raise InputError("NaN inside a window (only its context may lack samples)")
    return x


#: Largest sidecar or calibration JSON read, bytes (ours are well under 1 MiB).
MAX_JSON_BYTES = 64 << 20


def _read_json(path: Path, what: str) -> dict:
    try:
        if path.stat().st_size > MAX_JSON_BYTES:
            raise InputError(f"{what} is larger than {MAX_JSON_BYTES >> 20} MiB", file=path)
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError) as err:  # RecursionError: deep nesting
        raise InputError(f"unreadable {what} ({excerpt(str(err), 80)})", file=path) from None
    if not isinstance(obj, dict):
        raise InputError(f"{what} is not a JSON object", file=path)
    return obj


def check_calibration(obj: Any, contract: InputContract, file: str | os.PathLike) -> dict:
    """A calibration (``RUN/calibration.json``'s object) checked field by field at load.

    Args:
        obj: the JSON object.
        contract: the model's input contract (the spectral reference must be for its
            windows: ``sample_rate``, ``window_length``).
        file: where it came from, for the error line.

    Returns:
        ``obj``, safe for :mod:`~brakedist.data.guards` and the intervals to read.

    Raises:
        InputError: see :meth:`~brakedist.stats.conformal.Calibration.from_dict` and
            :func:`~brakedist.data.guards.check_reference`.
    """
    try:
        cal = Calibration.from_dict(obj)
        guards.check_reference(cal.ood)
        cal.check_model(contract.sample_rate, contract.window_length)
    except InputError as err:
        raise InputError(err.message, file=file) from None
    return obj


def read_calibration(path: str | os.PathLike, contract: InputContract | None = None) -> dict:
    """Read and check a ``calibration.json`` (one line, exit 2, where it is damaged).

    Args:
        path: the file.
        contract: the model's input contract, where known.
    """
    path = Path(path)
    obj = _read_json(path, "calibration")
    if contract is None:
        try:
            guards.check_reference(Calibration.from_dict(obj).ood)
        except InputError as err:
            raise InputError(err.message, file=path) from None
        return obj
    return check_calibration(obj, contract, path)


def _calibration_of(folder: Path, contract: InputContract) -> dict | None:
    path = folder / "calibration.json"
    return read_calibration(path, contract) if path.is_file() else None


def ort_session(path: str | os.PathLike | bytes, threads: int | None = None):
    """An ONNX Runtime CPU session with the settings the benchmarks found best.

    Args:
        path: the ``.onnx`` file (or its bytes).
        threads: intra-op threads (None: ONNX Runtime's default, one per core).

    Returns:
        ``onnxruntime.InferenceSession``.
    """
    try:
        # The runtime extra's: missing, it is one line below, not an import error.
        import onnxruntime as ort
    except ModuleNotFoundError:
        raise InputError("onnxruntime is not installed: pip install 'brakedist[runtime]'") from None
    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    # Fatal only: no fusion notes on stderr, and an error reaches the caller as an
    # exception (one line from the CLI), not as a log line beside it.
    so.log_severity_level = 4
    if threads is not None:
        so.intra_op_num_threads = int(threads)
        so.inter_op_num_threads = 1
    src = path if isinstance(path, bytes) else str(path)
    return ort.InferenceSession(src, so, providers=["CPUExecutionProvider"])


class OnnxPredictor(WindowOnly):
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
        self.contract = InputContract.from_sidecar(self.sidecar.get("contract"), side)
        cal = self.sidecar.get("calibration")
        self.calibration = None if cal is None else check_calibration(cal, self.contract, side)
        self.path = path
        try:
            self.session = ort_session(path, threads)
        except InputError:
            raise
        except Exception as err:  # noqa: BLE001 - ORT raises its own untyped errors
            raise InputError(
                f"not a model ONNX Runtime reads ({excerpt(str(err), 80)})", file=path
            ) from None
        self._input = _check_graph(self.session, self.contract.window_length, path)
        self.chunk = max(1, int(chunk))
        # One run on zero windows, in a chunk and alone: a graph that loads but cannot run
        # on the contract's windows (a reshape of its own, a wrong output) fails here.
        for n in sorted({1, self.chunk}):
            self.predict(np.zeros((n, 3, self.contract.window_length), np.float32))

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Distances (ft) of raw windows.

        Args:
            x: ``(n, 3, L)`` windows in g; with a context (``contract.context_samples``
                C > 0), ``(n, 3, C + L)``, the context first, NaN where there was none.

        Returns:
            ``(n,)`` float64.
        """
        x = _check_windows(x, self.contract.window_length)
        out = np.empty(len(x), dtype=np.float64)
        for i in range(0, len(x), self.chunk):
            out[i : i + self.chunk] = self._run(x[i : i + self.chunk])
        return out

    def _run(self, x: np.ndarray) -> np.ndarray:
        """One ONNX Runtime call: ``(n, 3, L)`` -> ``(n,)``, or one line where it fails."""
        try:
            y = self.session.run(None, {self._input: x})[0]
        except Exception as err:  # noqa: BLE001 - ORT raises its own untyped errors
            raise InputError(
                f"the model failed on {len(x)} window(s) of the contract's shape "
                f"({excerpt(_ort_reason(err), 120)})",
                file=self.path,
            ) from None
        y = np.asarray(y)
        if y.dtype.kind != "f" or y.size != len(x) or y.ndim not in (1, 2):
            raise InputError(
                f"the model gave {y.dtype} of shape {list(y.shape)} for {len(x)} window(s); "
                "the contract is one float distance per window",
                file=self.path,
            )
        return y.reshape(len(x)).astype(np.float64)


def _ort_reason(err: Exception) -> str:
    """The informative part of an ONNX Runtime error: its status message, without the
    source location and C++ signature it starts with."""
    text = str(err)
    text = text.split("Status Message:", 1)[-1]
    text = re.sub(r"^\s*\S+:\d+ \S+?\(.*?\)( [^.]*? was false\.)? ", "", text)
    return " ".join(text.split())


#: ONNX element types a distance may come out as (the contract's is float32).
_FLOAT_OUTPUTS = ("tensor(float)", "tensor(double)", "tensor(float16)")


def _check_graph(session, length: int, path: Path) -> str:
    """The graph's inputs and outputs against the contract; the input's name.

    The contract: one input of float32 ``(batch, 3, L)`` with a dynamic batch axis
    (windows come in chunks) and one output of floats ``(batch,)`` (``(batch, 1)`` is
    taken too).

    Raises:
        InputError: another number of inputs or outputs, another dtype, rank, channel
            count or window length than the sidecar's.
    """
    ins, outs = session.get_inputs(), session.get_outputs()

    def refuse(what: str) -> InputError:
        return InputError(f"graph does not fit the sidecar's contract: {what}", file=path)

    if len(ins) != 1:
        raise refuse(f"{len(ins)} inputs, not one")
    if len(outs) != 1:
        raise refuse(f"{len(outs)} outputs, not one")
    x, y = ins[0], outs[0]
    if x.type != "tensor(float)":
        raise refuse(f"input of {x.type}, not tensor(float)")
    shape = list(x.shape or [])

    def fixed(d) -> bool:
        return isinstance(d, int) and d > 0

    if len(shape) != 3 or shape[1] != 3 or (fixed(shape[2]) and shape[2] != length):
        raise refuse(f"input of shape {shape}, not [batch, 3, {length}]")
    if fixed(shape[0]):
        raise refuse(f"a fixed batch of {shape[0]} windows (the batch axis must be dynamic)")
    if y.type not in _FLOAT_OUTPUTS:
        raise refuse(f"output of {y.type}, not tensor(float)")
    oshape = list(y.shape or [])
    if not (len(oshape) == 1 or (len(oshape) == 2 and oshape[1] == 1)):
        raise refuse(f"output of shape {oshape}, not [batch]")
    return x.name


class TorchPredictor(WindowOnly):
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
            # torch loads only for a run folder or .ckpt: an .onnx needs none.
            from brakedist.runfolder import load_run

            _, ckpt_path = load_run(path)
        self.ckpt_path = ckpt_path
        self._ckpt = read_model_file(ckpt_path)
        meta = self._ckpt[META_KEY]
        c = meta["contract"]
        self.contract = InputContract(
            sample_rate=float(c["sample_rate"]),
            window_length=int(c["window_length"]),
            model=meta["model"],
            axes=tuple(c.get("channels", AXES)),
            units=c.get("units", "g"),
            data_sha256=None,  # known once exported (the export reads the data set)
        )
        self.calibration = _calibration_of(ckpt_path.parent, self.contract)
        self._module = None

    @property
    def module(self):
        """The ``BrakeRegressor`` in eval mode (built on first use)."""
        if self._module is None:
            # torch loads only when a torch model is served.
            from brakedist.train.checkpoint import load_checkpoint

            self._module, _ = load_checkpoint(self.ckpt_path, self._ckpt)
            self._ckpt = None  # the weights now live in the module
        return self._module

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Distances (ft) of raw windows.

        Args:
            x: ``(n, 3, L)`` windows in g; with a context (``contract.context_samples``
                C > 0), ``(n, 3, C + L)``, the context first, NaN where there was none.

        Returns:
            ``(n,)`` float64.
        """
        # torch loads only when a torch model is served.
        from brakedist.train.checkpoint import predict

        x = _check_windows(x, self.contract.window_length)
        return predict(self.module, x, batch_size=BATCH).astype(np.float64)


class OrderTrackPredictor:
    """The ``ordertrack`` model (``model.npz``, NumPy/SciPy: nothing to export).

    Args:
        path: the ``.npz`` file.
        window_length: window the predictions are made on (None: the file's own, the length
            the tracker was fitted on).
    """

    def __init__(self, path: str | os.PathLike, window_length: int | None = None):
        # SciPy (the tracker's spectra) loads only when an ordertrack file is served.
        from brakedist.models.ordertrack import OrderTracker

        path = Path(path)
        self.tracker = OrderTracker.load(path)
        self.contract = InputContract(
            sample_rate=float(self.tracker.sample_rate),
            window_length=int(window_length or self.tracker.window_length),
            model=self.tracker.name,
            # ordertrack+context: each input holds this many samples before its window
            # (NaN where the signal began later), context_samples + window_length in all
            context_samples=int(self.tracker.context_samples),
        )
        self.calibration = _calibration_of(path.parent, self.contract)
        self.measured_speed_mps: float | None = None
        self.monitor = None  # the vehicle check over a stream (watch_vehicle)

    def watch_vehicle(self, hop: int | None):
        """Run the vehicle check (``VehicleMonitor``) over the windows predicted from now on,
        taken as a stream with ``hop`` samples between windows (None: no check, and none a
        caller started before): where it says refit, a window gets the coarse distance and
        the flags ``vehicle`` and ``fallback``. Returns the monitor (None without one)."""
        from brakedist.models.ordertrack.vehicle_check import VehicleMonitor  # with the tracker

        if hop is None:
            self.monitor = None
            return None
        floor = self.tracker.state.rolling_floor_g  # None in an older file
        self.monitor = VehicleMonitor(self.tracker.config, floor, self.contract.window_length, hop)
        return self.monitor

    def use_measured_speed(self, speed_mps: float) -> None:
        """Predict as ``ordertrack+speed``: fuse each window's speed with this measured one.

        Raises:
            InputError: a speed that is not finite and positive, or a file fitted without a
                speed channel (no fusion in it).
        """
        if self.tracker.speed_fusion is None:
            raise InputError(
                "this ordertrack model was fitted without a speed channel: it takes no "
                "measured speed (fit it on a data set with measured_speed_mph)"
            )
        if not (np.isfinite(speed_mps) and speed_mps > 0):
            raise InputError(f"measured speed {float(speed_mps):g} m/s is not finite and positive")
        self.measured_speed_mps = float(speed_mps)
        # A new contract, not an edit: one read before (a caller's) stays as it was.
        self.contract = dataclasses.replace(self.contract, model="ordertrack+speed")

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Distances (ft) of raw windows.

        Args:
            x: ``(n, 3, L)`` windows in g; with a context (``contract.context_samples``
                C > 0), ``(n, 3, C + L)``, the context first, NaN where there was none.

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
        track in training); ``vehicle`` (only under :meth:`watch_vehicle`): the vehicle
        check says refit, so the coarse speed is used; ``short_context`` (``ordertrack+context``
        only): the window had under ``context_read_s`` of signal before it (a span's or a
        stream's first windows) and was read as the quarter-second tracker reads it.

        Args:
            x: ``(n, 3, L)`` windows in g (with a context, ``(n, 3, C + L)``).
        """
        if self.measured_speed_mps is None and self.tracker.name == "ordertrack+speed":
            raise InputError(
                "an ordertrack+speed model predicts with the session's measured speed: "
                "pass --speed-mph (or use an ordertrack run)"
            )
        c = self.contract.context_samples
        x = _check_windows(x, self.contract.input_samples, allow_nan=c)
        det = self.tracker.predict_details(x)
        moved = (
            np.zeros(len(x), bool)
            if self.monitor is None
            else self.monitor.update(x[..., c:], det["ood"])
        )
        for k, c in (("distance_ft", "coarse_distance_ft"), ("speed_mps", "coarse_speed_mps")):
            det[k] = np.where(moved, det[c], det[k])
        # The flags' names live with the tracker (loaded with it: SciPy only for a tracker).
        from brakedist.models.ordertrack.tracker import model_flags

        flags = model_flags(det, moved)
        if self.measured_speed_mps is None:
            return np.asarray(det["distance_ft"], dtype=np.float64), flags
        vm = np.full(len(x), self.measured_speed_mps)
        fused = self.tracker.speed_fusion.predict(
            det["speed_mps"], vm, det["surface"], det["ood"] | moved
        )
        return np.asarray(fused["distance_ft"], dtype=np.float64), flags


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
    model = RunFolder(path).model_file() if path.is_dir() else None
    if model is not None and model.suffix == ".npz":  # a tracker's run (or model) folder
        return OrderTrackPredictor(model)
    try:
        import torch  # noqa: F401 - only to say in one line which extra is missing
    except ModuleNotFoundError:
        raise InputError(
            "a run folder or checkpoint needs torch: pip install 'brakedist[train]', "
            "or export it (brakedist export RUN) and predict with the .onnx file",
            file=path,
        ) from None
    return TorchPredictor(path)
