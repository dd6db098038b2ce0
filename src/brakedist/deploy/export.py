"""``brakedist export``: a trained run as one self-contained ONNX file and a JSON sidecar.

The graph takes RAW windows ``x: (batch, 3, L)`` float32 in g (the normalisation is inside
it, as in the checkpoint) and returns ``distance_ft: (batch,)``; the batch axis is dynamic,
L is the trained length. Weights are stored inside the file (no external data). The
sidecar ``MODEL.json`` holds the input contract, the training data's hash, the package
version, the parity check against torch, the int8 figures, and the run's calibration.

torch (and onnx, onnxscript, onnxruntime: the ``export`` extra) are needed here; the file
it writes is read by :mod:`brakedist.deploy.runtime` with onnxruntime alone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from brakedist import __version__
from brakedist.data.dataset import load_dataset
from brakedist.data.windows import gather, labels_for
from brakedist.deploy.onnx_graph import INPUT_NAME, OPSET, OUTPUT_NAME, onnx_bytes
from brakedist.deploy.quantize import METHOD, PERCENTILE, quantize_int8
from brakedist.deploy.runtime import (
    AXES,
    SIDECAR_FORMAT,
    TorchPredictor,
    _calibration_of,
    ort_session,
)
from brakedist.errors import InputError
from brakedist.io import atomic_write, write_json
from brakedist.ownership import own_folder, reading_folder
from brakedist.runfolder import load_run, split_for

#: Largest |ORT - torch| accepted at export: PARITY_FT plus PARITY_REL of the prediction.
#: Two fp32 runtimes sum in other orders (and other CPUs pick other kernels: AVX2 against
#: AVX-512), so the difference grows with the output; 1e-5 of it is about 80 fp32 ulps.
PARITY_FT = 1e-3
PARITY_REL = 1e-5


def parity_excess(got: np.ndarray, ref: np.ndarray) -> float:
    """Largest ``|got - ref| - (PARITY_FT + PARITY_REL |ref|)``, ft: <= 0 is parity."""
    ref = np.asarray(ref, np.float64)
    tol = PARITY_FT + PARITY_REL * np.abs(ref)
    return float(np.max(np.abs(np.asarray(got, np.float64) - ref) - tol))


#: Training windows that calibrate the int8 activation ranges; test windows that score it.
N_CALIBRATION = 128
N_TEST = 512


def _run_ort(model: bytes, x: np.ndarray, threads: int | None = None) -> np.ndarray:
    sess = ort_session(model, threads)
    return np.concatenate(
        [sess.run(None, {INPUT_NAME: x[i : i + 256]})[0] for i in range(0, len(x), 256)]
    ).astype(np.float64)


def _seconds(model: bytes, x: np.ndarray, repeats: int = 3) -> float:
    """Best-of-``repeats`` wall time of one pass over ``x`` on one thread."""
    sess = ort_session(model, threads=1)
    sess.run(None, {INPUT_NAME: x[:2]})  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        sess.run(None, {INPUT_NAME: x})
        best = min(best, time.perf_counter() - t)
    return best


def data_sha256(ds, sessions) -> str:
    """The training data's hash: file, label, span and float32 samples of each session.

    Args:
        ds: the loaded data set.
        sessions: training session ids, in order.

    Returns:
        Hex SHA-256 over, per session, ``file\\nlabel\\nvalid_start\\nvalid_stop\\n`` and the
        valid span's samples as little-endian float32 ``(n, 3)``.
    """
    h = hashlib.sha256(b"brakedist-train-data-1\n")
    for s in sessions:
        e = ds.entries[int(s)]
        h.update(f"{e.file}\n{e.label_ft!r}\n{e.valid_start}\n{e.valid_stop}\n".encode())
        h.update(np.ascontiguousarray(ds.valid(int(s)), dtype="<f4").tobytes())
    return h.hexdigest()


def _run_windows(spec, length: int, progress: bool) -> dict[str, Any] | None:
    """Training and test windows of a run, and its data hash; None without the data set."""
    if spec is None or not Path(spec.dataset).exists():
        return None
    ds = load_dataset(spec.dataset, progress=progress, min_window=length)
    split = split_for(ds, spec)
    rng = np.random.default_rng([spec.seed, 8])

    def pick(table, n):
        if len(table) > n:
            table = table.subset(np.sort(rng.choice(len(table), size=n, replace=False)))
        return table

    cal, test = pick(split.train, N_CALIBRATION), pick(split.test, N_TEST)
    return {
        "sha256": data_sha256(ds, split.sessions("train")),
        "dataset": str(spec.dataset),
        "calibration": gather(ds, cal),
        "test": gather(ds, test),
        "test_labels": labels_for(ds, test).astype(np.float64),
    }


def export_run(
    run: str | os.PathLike,
    out: str | os.PathLike | None = None,
    *,
    int8: bool = False,
    progress: bool = False,
) -> dict:
    """Export a trained run (or checkpoint) to ``MODEL.onnx`` and its sidecar ``MODEL.json``.

    Args:
        run: run folder or ``.ckpt``.
        out: the ``.onnx`` to write (default ``RUN/model.onnx``, ``RUN/model.int8.onnx``
            with ``int8``).
        int8: quantise (static, calibrated on the run's training windows) and measure its
            MAE against the float model's on the run's test windows.
        progress: progress bar while the data set loads.

    Returns:
        The sidecar (also written), with ``"model_file"`` naming the ``.onnx``.

    Raises:
        InputError: not a run or checkpoint; ``int8`` without the run's data set; an
            ``out`` not ending in ``.onnx``.
        RuntimeError: the exported graph disagrees with torch by more than 1e-3 ft.
    """
    run = Path(run)
    folder = run if run.is_dir() else run.parent
    out = Path(out) if out is not None else folder / ("model.int8.onnx" if int8 else "model.onnx")
    if out.suffix != ".onnx":
        raise InputError(
            "--out must end in .onnx (the sidecar gets the same stem, .json)", file=out
        )
    # Into the run: it is owned (a failed export leaves nothing); elsewhere, read under its
    # lock shared. Either way never while train or calibrate writes it.
    inside = out.parent.resolve() == folder.resolve()
    with own_folder(folder) if inside else reading_folder(folder):
        return _export(run, out, int8, progress)


def _export(run: Path, out: Path, int8: bool, progress: bool) -> dict:
    """export_run's body, under the run folder's lock."""
    tp = TorchPredictor(run)
    module = tp.module
    length = tp.contract.window_length
    spec = None
    if (tp.ckpt_path.parent / "run.json").is_file():
        spec, _ = load_run(tp.ckpt_path.parent)
    folder = tp.ckpt_path.parent
    data = _run_windows(spec, length, progress)
    if int8 and data is None:
        raise InputError(
            "--int8 needs the run's data set (run.json names it) to calibrate", file=run
        )

    model = onnx_bytes(module, length)
    parity, n_parity = _parity(tp, model, data, length)

    side: dict[str, Any] = {
        "format": SIDECAR_FORMAT,
        # The run's contract with the data's hash; the graph reads the contract's axes in g.
        "contract": dataclasses.replace(
            tp.contract,
            axes=tuple(AXES),
            units="g",
            data_sha256=None if data is None else data["sha256"],
            version=__version__,
        ).to_dict(),
        "input": {"name": INPUT_NAME, "shape": ["batch", 3, length], "dtype": "float32"},
        "output": {"name": OUTPUT_NAME, "shape": ["batch"], "dtype": "float32"},
        "normalisation": {
            "in_graph": True,
            "mean_g": module.norm_mean.tolist(),
            "std_g": module.norm_std.tolist(),
        },
        "opset": OPSET,
        "source": {
            "checkpoint": str(tp.ckpt_path.resolve()),
            "dataset": None if data is None else data["dataset"],
        },
        "parity": {
            "max_abs_diff_ft": parity,
            "windows": n_parity,
            "on": "test windows" if data is not None else "noise at the data's scale",
        },
        "quantization": None,
        "calibration": _calibration_of(folder, tp.contract),
    }
    if int8:
        model, side["quantization"] = _quantized(model, data)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, model, fsync=True)
    write_json(out.with_suffix(".json"), side)
    return {**side, "model_file": str(out)}


def _parity(tp: TorchPredictor, model: bytes, data: dict | None, length: int):
    """``(largest difference, ft; windows compared)`` of the graph against torch, refused
    past the tolerance. On real windows where the data set is there, else on noise at the
    data's scale."""
    module = tp.module
    if data is not None:
        xp = data["test"][:64]
    else:
        g = np.random.default_rng(0)
        m, s = module.norm_mean.numpy(), module.norm_std.numpy()
        xp = m[None, :, None] + s[None, :, None] * g.standard_normal((16, 3, length))
        xp = xp.astype(np.float32)
    ref = tp.predict(xp)
    got = _run_ort(model, xp)
    parity = float(np.abs(got - ref).max())
    if not parity_excess(got, ref) <= 0:
        raise RuntimeError(
            f"exported graph differs from torch by {parity:.3g} ft "
            f"(> {PARITY_FT} ft + {PARITY_REL:g} of the prediction)"
        )
    return parity, len(xp)


def _quantized(model: bytes, data: dict) -> tuple[bytes, dict]:
    """The int8 graph, calibrated on the run's windows, and how it compares on its test
    windows (error, agreement, speed on one thread)."""
    q = quantize_int8(model, data["calibration"])
    xt, yt = data["test"], data["test_labels"]
    p32, p8 = _run_ort(model, xt), _run_ort(q, xt)
    mae32, mae8 = float(np.abs(p32 - yt).mean()), float(np.abs(p8 - yt).mean())
    t32, t8 = _seconds(model, xt[:256]), _seconds(q, xt[:256])
    return q, {
        "method": "onnxruntime quantize_static, QDQ, Conv/Gemm/MatMul only, per-channel "
        f"int8 weights, uint8 activations, {METHOD} calibration ({PERCENTILE}th)",
        "calibration_method": METHOD,
        "calibration_percentile": PERCENTILE,
        "calibration_windows": len(data["calibration"]),
        "test_windows": len(xt),
        "mae_ft_float": mae32,
        "mae_ft_int8": mae8,
        "mae_change_ft": mae8 - mae32,
        "mean_abs_diff_ft": float(np.abs(p8 - p32).mean()),
        "max_abs_diff_ft": float(np.abs(p8 - p32).max()),
        "within_0_1_ft": bool(abs(mae8 - mae32) <= 0.1),
        "seconds_float_1thread": t32,
        "seconds_int8_1thread": t8,
        "speedup": t32 / t8,
        "timed_windows": min(256, len(xt)),
    }
