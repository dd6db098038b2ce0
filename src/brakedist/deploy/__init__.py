"""From a trained run to something a car can run.

- :mod:`~brakedist.deploy.export`: ``brakedist export`` (ONNX, int8), needs torch; the
  graph it writes is built by :mod:`~brakedist.deploy.onnx_graph` (1D stacks as 2D,
  BatchNorm folded) and quantised by :mod:`~brakedist.deploy.quantize`.
- :mod:`~brakedist.deploy.runtime`: :func:`load_predictor` and :func:`predict_file`; an
  exported model needs only numpy and onnxruntime (the ``runtime`` extra).
- :mod:`~brakedist.deploy.input_contract`: :class:`InputContract`, the frozen input contract every
  loaded model holds (and an exported model's sidecar writes).

Nothing is imported here, so that ``import brakedist.deploy.runtime`` pulls no torch.
"""
