"""Data-parallel training on 2 CPU processes (gloo, ddp_spawn) matches one process.

The linear baseline has no BatchNorm (whose statistics are per process on CPU), so two
processes, each taking half of every global batch, with gradients averaged, run the same
optimisation as one process; the epoch MAEs are summed across processes. The tolerance,
1e-4 ft (relative 1e-5 on ~20 ft), allows for float summation order only: a metric
averaged per process instead of per window, or a batch seen twice, is off by far more.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from brakedist.train import ModelSpec, TrainConfig, fit
from brakedist.train.callbacks import read_curves

L = 256
TOL_FT = 1e-4


def _data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 0.1, (n, 3, L)).astype(np.float32)
    y = (20 + 40 * x[:, 0, :8].mean(1) + rng.normal(0, 0.5, n)).astype(np.float32)
    return x, y


def _fit(tmp_path, devices: int) -> list[dict]:
    # 90 windows, global batch 16: a short last batch (10) is split 5/5.
    # 37 validation windows over batches of 256: one process sees all, the other none.
    cfg = TrainConfig.from_preset(
        "quick",
        epochs=3,
        batch_size=16,
        lr=1e-2,
        devices=devices,
        strategy="ddp_spawn" if devices > 1 else "auto",
    )
    spec = ModelSpec("linear", L, 25_000.0, norm_mean=[0, 0, 0], norm_std=[0.1, 0.1, 0.1])
    res = fit(
        spec,
        _data(90, 0),
        _data(37, 1),
        cfg,
        tmp_path / f"d{devices}",
        progress=False,
    )
    assert res.epochs_run == 3
    return read_curves(res.curves_csv)


@pytest.mark.slow  # ~35 s on 2 cores: two spawned processes import torch and Lightning
@pytest.mark.skipif(not torch.distributed.is_available(), reason="no torch.distributed")
def test_two_cpu_processes_match_one(tmp_path):
    one = _fit(tmp_path, 1)
    two = _fit(tmp_path, 2)
    assert len(one) == len(two) == 3
    for a, b in zip(one, two, strict=True):
        for k in ("train_l1", "val_l1"):
            assert abs(a[k] - b[k]) < TOL_FT, (k, a, b)
    # Training moved the metrics (the check compares something that changes).
    assert one[-1]["val_l1"] < one[0]["val_l1"]
