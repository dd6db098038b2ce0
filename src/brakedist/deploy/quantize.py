"""Static int8 quantisation of an exported model with ONNX Runtime's quantiser.

Needs onnx and onnxruntime (the ``export`` extra); the quantised file runs under the
``runtime`` extra like the float one.
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

import numpy as np

from brakedist.deploy.onnx_graph import INPUT_NAME


class _Windows:
    """An ``onnxruntime.quantization.CalibrationDataReader`` over windows, 16 at a time."""

    def __init__(self, x: np.ndarray):
        self._batches = iter([x[i : i + 16] for i in range(0, len(x), 16)])

    def get_next(self) -> dict[str, np.ndarray] | None:
        b = next(self._batches, None)
        return None if b is None else {INPUT_NAME: np.ascontiguousarray(b, np.float32)}


def quantize_int8(model: bytes, calibration: np.ndarray) -> bytes:
    """Static int8 quantisation of the products (QDQ, per-channel int8 weights, uint8 acts).

    Args:
        model: the float model.
        calibration: ``(n, 3, L)`` training windows in g that set the activation ranges.

    Returns:
        The quantised model, checked.
    """
    # onnx and the quantiser (the export extra): loaded only when a model is quantised.
    import onnx
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with tempfile.TemporaryDirectory(prefix="brakedist-int8-") as tmp:
        f32, pre, q8 = (Path(tmp) / n for n in ("f32.onnx", "pre.onnx", "int8.onnx"))
        f32.write_bytes(model)
        quant_pre_process(str(f32), str(pre), skip_symbolic_shape=True)
        # Its root-logger notes (per-channel axes of BN weights it leaves float) are noise.
        logging.disable(logging.WARNING)
        try:
            quantize_static(
                str(pre),
                str(q8),
                _Windows(calibration),
                quant_format=QuantFormat.QDQ,
                activation_type=QuantType.QUInt8,
                weight_type=QuantType.QInt8,
                per_channel=True,
                # Only the products: quantising physnet's and specnet's normalisation and
                # spectral stages shifted every prediction by 1.5-2.4 ft; with products only,
                # by <= 0.05 ft (quick runs, 52 test windows).
                op_types_to_quantize=["Conv", "Gemm", "MatMul"],
            )
        finally:
            logging.disable(logging.NOTSET)
        proto = onnx.load(str(q8))
    onnx.checker.check_model(proto, full_check=True)
    return proto.SerializeToString()
