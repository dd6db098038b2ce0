"""Static int8 quantisation of an exported model with ONNX Runtime's quantiser.

Needs onnx and onnxruntime (the ``export`` extra); the quantised file runs under the
``runtime`` extra like the float one.
"""

from __future__ import annotations

import contextlib
import io
import logging
import tempfile
from pathlib import Path

import numpy as np

from brakedist.deploy.onnx_graph import INPUT_NAME

#: Products that are quantised. Only the products: quantising physnet's and specnet's
#: normalisation and spectral stages shifted every prediction by 1.5-2.4 ft; with products
#: only, by <= 0.05 ft (quick runs, 52 test windows).
PRODUCTS = ("Conv", "Gemm", "MatMul")
#: Activation-range calibration methods offered (onnxruntime's ``CalibrationMethod``).
METHODS = ("minmax", "percentile", "entropy")
#: The export's: on resnet2d, MinMax moved the MAE by +0.157 ft on a quick-profile run and
#: the 99.999th percentile by +0.074 ft; on a run of another seed -0.082 / -0.069 ft; on two
#: default-profile runs both stayed within 0.01 ft (docs/deployment.md, on the runs' test windows).
METHOD, PERCENTILE = "percentile", 99.999


class _Windows:
    """An ``onnxruntime.quantization.CalibrationDataReader`` over windows, ``batch`` at a time.

    The histogram calibrators (percentile, entropy) stack every batch's activations into one
    array, so they need batches of one size: ``batch=1`` there.
    """

    def __init__(self, x: np.ndarray, batch: int = 16):
        self._batches = iter([x[i : i + batch] for i in range(0, len(x), batch)])

    def get_next(self) -> dict[str, np.ndarray] | None:
        b = next(self._batches, None)
        return None if b is None else {INPUT_NAME: np.ascontiguousarray(b, np.float32)}


def end_products(proto) -> list[str]:
    """Names of the graph's first and last product nodes (the input conv, the output layer).

    Args:
        proto: an ``onnx.ModelProto`` (nodes in topological order, as ONNX requires).

    Returns:
        The names, first then last (one name if the graph has a single product).
    """
    names = [n.name for n in proto.graph.node if n.op_type in PRODUCTS]
    return list(dict.fromkeys(names[:1] + names[-1:]))


def quantize_int8(
    model: bytes,
    calibration: np.ndarray,
    *,
    method: str = METHOD,
    keep_ends_float: bool = False,
    percentile: float = PERCENTILE,
) -> bytes:
    """Static int8 quantisation of the products (QDQ, per-channel int8 weights, uint8 acts).

    Args:
        model: the float model.
        calibration: ``(n, 3, L)`` training windows in g that set the activation ranges.
        method: activation ranges from the calibration windows' ``minmax``, a
            ``percentile`` of their magnitudes, or the ``entropy`` (KL) optimum.
        keep_ends_float: leave the first and the last product (:func:`end_products`) in
            float: the layers int8 hurts most, for a small share of the multiply-adds.
        percentile: the percentile of ``method="percentile"``.

    Returns:
        The quantised model, checked.

    Raises:
        ValueError: an unknown ``method``.
    """
    # onnx and the quantiser (the export extra): loaded only when a model is quantised.
    import onnx
    from onnxruntime.quantization import (
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process  # the same

    calib = {
        "minmax": CalibrationMethod.MinMax,
        "percentile": CalibrationMethod.Percentile,
        "entropy": CalibrationMethod.Entropy,
    }
    if method not in calib:
        raise ValueError(f"unknown calibration method {method!r} (one of {', '.join(METHODS)})")
    extra = {"CalibPercentile": float(percentile)} if method == "percentile" else {}
    with tempfile.TemporaryDirectory(prefix="brakedist-int8-") as tmp:
        f32, pre, q8 = (Path(tmp) / n for n in ("f32.onnx", "pre.onnx", "int8.onnx"))
        f32.write_bytes(model)
        quant_pre_process(str(f32), str(pre), skip_symbolic_shape=True)
        exclude = end_products(onnx.load(str(pre))) if keep_ends_float else []
        # Its root-logger notes (per-channel axes of BN weights it leaves float) and the
        # histogram calibrators' prints are noise, and stdout is `export --json`'s.
        logging.disable(logging.WARNING)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                quantize_static(
                    str(pre),
                    str(q8),
                    _Windows(calibration, 16 if method == "minmax" else 1),
                    quant_format=QuantFormat.QDQ,
                    activation_type=QuantType.QUInt8,
                    weight_type=QuantType.QInt8,
                    per_channel=True,
                    op_types_to_quantize=list(PRODUCTS),
                    nodes_to_exclude=exclude,
                    calibrate_method=calib[method],
                    extra_options=extra,
                )
        finally:
            logging.disable(logging.NOTSET)
        proto = onnx.load(str(q8))
    onnx.checker.check_model(proto, full_check=True)
    return proto.SerializeToString()
