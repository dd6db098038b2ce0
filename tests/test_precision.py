"""--precision: bf16-mixed really trains in bf16, close to fp32; "auto" picks per model.

A small paper ResNet (1D, 256 samples) on 64 windows: its convolutions run in bf16.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from brakedist.errors import InputError
from brakedist.modelfile import read_model_file
from brakedist.train import TrainConfig, fit
from brakedist.train.callbacks import read_curves
from brakedist.train.hardware import resolve_precision, trainer_kwargs

L = 256


def _data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 0.1, (n, 3, L)).astype(np.float32)
    y = (20 + 40 * x[:, 0, :8].mean(1) + rng.normal(0, 0.5, n)).astype(np.float32)
    return x, y


def _fit(tmp_path, precision: str):
    cfg = TrainConfig.from_preset("quick", epochs=2, batch_size=16, lr=1e-2, precision=precision)
    res = fit(
        "resnet1d",
        _data(64, 0),
        _data(32, 1),
        cfg,
        tmp_path / precision,
        length=L,
        sample_rate=25_000.0,
        norm_mean=[0, 0, 0],
        norm_std=[0.1, 0.1, 0.1],
        progress=False,
    )
    return res, read_curves(res.curves_csv)


@pytest.mark.slow  # two fits: ~20 s on 2 idle cores, more when they are shared
def test_bf16_trains_in_bf16_and_stays_close_to_fp32(tmp_path):
    r32, c32 = _fit(tmp_path, "32")
    r16, c16 = _fit(tmp_path, "bf16")
    meta = read_model_file(r16.best_checkpoint)["brakedist"]
    assert meta["train_config"]["precision"] == "bf16"
    # Weights stay fp32 under bf16-mixed.
    sd = read_model_file(r16.best_checkpoint)["state_dict"]
    assert all(v.dtype == torch.float32 for v in sd.values() if v.is_floating_point())
    v32, v16 = c32[-1]["val_l1"], c16[-1]["val_l1"]
    assert v32 != v16  # bf16 arithmetic really ran (an fp32 run would be bit-identical)
    # And it stays close: under 5 % on a CPU with native bf16 (AMX or AVX512-BF16, the
    # machine `auto` picks bf16 on). Without it (an AVX2-only AMD EPYC) the bf16 kernels
    # take another path and two epochs of this toy drift further apart (9.3 % measured), so
    # the bound there only catches a broken path (a diverged or 0.125-ft-rounded output).
    from brakedist.train.hardware import cpu_has_bf16

    bound = 0.05 if cpu_has_bf16() else 0.15
    assert abs(v32 - v16) < bound * v32, (v32, v16)


def test_output_layer_runs_in_fp32_under_autocast():
    from brakedist.train.hardware import fp32_head
    from brakedist.train.module import BrakeRegressor

    m = BrakeRegressor("resnet1d", L, 25_000.0, [0, 0, 0], [0.1, 0.1, 0.1], init_bias=30.0)
    x = torch.randn(4, 3, L) * 0.1
    with torch.autocast("cpu", dtype=torch.bfloat16):
        plain = m(x)
        fp32_head(m.model)
        patched = m(x)
    assert plain.dtype == torch.bfloat16 and patched.dtype == torch.float32
    assert set(m.state_dict()) == set(
        BrakeRegressor("resnet1d", L, 25_000.0, [0] * 3, [0.1] * 3).state_dict()
    )


def test_auto_precision_is_per_model_and_device():
    assert resolve_precision("32", "resnet2d", "cpu") == "32"
    assert resolve_precision("bf16", "specnet", "cpu") == "bf16"
    assert resolve_precision("auto", "specnet", "cpu") == "32"
    assert resolve_precision("auto", "physnet", "cpu") == "32"
    from brakedist.train.hardware import cpu_has_bf16

    assert resolve_precision("auto", "resnet2d", "cpu") == ("bf16" if cpu_has_bf16() else "32")
    assert resolve_precision("auto", "resnet1d", "cpu") == ("bf16" if cpu_has_bf16() else "32")


def test_trainer_settings():
    kw = trainer_kwargs(TrainConfig(precision="bf16"), "linear")
    assert kw["precision"] == "bf16-mixed" and kw["accelerator"] == "auto"
    assert kw["use_distributed_sampler"] is False and "strategy" not in kw
    if not torch.cuda.is_available():
        assert kw["deterministic"] is True
    kw = trainer_kwargs(TrainConfig(precision="32", devices=2, strategy="ddp_spawn"), "linear")
    assert kw["precision"] == "32-true" and kw["devices"] == 2 and kw["strategy"] == "ddp_spawn"
    kw = trainer_kwargs(TrainConfig(devices=4, nodes=2, batch_size=64, strategy="ddp"), "linear")
    assert kw["num_nodes"] == 2 and kw["devices"] == 4 and kw["strategy"] == "ddp"


@pytest.mark.parametrize(
    "kw",
    [
        {"precision": "16"},
        {"strategy": "fsdp"},
        {"devices": 0},
        {"devices": 3, "batch_size": 64},
        {"nodes": 0},
        {"devices": 2, "nodes": 3, "batch_size": 64},
    ],
)
def test_bad_settings_are_input_errors(kw):
    with pytest.raises(InputError):
        TrainConfig(**kw)
