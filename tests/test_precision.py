"""--precision: bf16-mixed trains in bf16, close to fp32; "auto" picks per model and CPU kind.

A small paper ResNet (1D, 256 samples) on 64 windows: its convolutions run in bf16.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from brakedist.errors import InputError
from brakedist.modelfile import read_model_file
from brakedist.models.registry import list_models
from brakedist.train import ModelSpec, TrainConfig, fit, hardware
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
    spec = ModelSpec("resnet1d", L, 25_000.0, norm_mean=[0, 0, 0], norm_std=[0.1, 0.1, 0.1])
    res = fit(
        spec,
        _data(64, 0),
        _data(32, 1),
        cfg,
        tmp_path / precision,
        progress=False,
    )
    return res, read_curves(res.curves_csv)


# How far two epochs of this toy may drift apart in bf16 (|val L1 bf16 - fp32| / fp32), per
# CPU kind (brakedist.train.hardware.cpu_kind), from what was measured on each: the bf16
# kernels differ between kinds and so does the drift; the same kind gives the same figures
# (deterministic kernels, fixed seed). A bound about 1.5x the drift measured catches a
# broken path (a diverged or 0.125-ft-rounded output) without failing a working one.
# - amx (2-core Sapphire Rapids): under 5 % (the exact figure was not recorded).
# - avx512_bf16 (2-core AMD EPYC, family 26, Zen 5, no AMX): 7.0 % (fp32 1.317, bf16 1.224).
# - avx2 (2-core AMD EPYC, AVX2 only; bf16 emulated): 9.3 % (1.324 vs 1.201).
# - other: not measured; the loosest bound.
DRIFT_BOUND = {"amx": 0.05, "avx512_bf16": 0.10, "avx2": 0.15, "other": 0.15}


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
    bound = DRIFT_BOUND[hardware.cpu_kind()]
    assert abs(v32 - v16) < bound * v32, (v32, v16, hardware.cpu_kind())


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
    # On this CPU, auto follows its kind's row of the table.
    for name in ("resnet2d", "resnet1d", "specnet", "physnet", "linear"):
        want = "bf16" if name in hardware.BF16_NETS[hardware.cpu_kind()] else "32"
        assert resolve_precision("auto", name, "cpu") == want


# What auto picks on each CPU kind, as measured there (BF16_NETS' comment has the figures).
AUTO_BF16 = {
    "amx": {"resnet2d", "resnet1d"},
    "avx512_bf16": {"resnet2d"},
    "avx2": set(),
    "other": set(),
}


@pytest.mark.parametrize("kind", hardware.CPU_KINDS)
def test_auto_precision_per_cpu_kind(monkeypatch, kind):
    monkeypatch.setattr(hardware, "cpu_kind", lambda: kind)
    models = [i.name for i in list_models()]
    got = {m for m in models if resolve_precision("auto", m, "cpu") == "bf16"}
    assert got == AUTO_BF16[kind]
    assert hardware.cpu_has_bf16() == (kind in ("amx", "avx512_bf16"))
    # An explicit precision is never overridden.
    assert resolve_precision("32", "resnet2d", "cpu") == "32"
    assert resolve_precision("bf16", "linear", "cpu") == "bf16"


def test_every_cpu_kind_has_a_row_and_a_drift_bound():
    assert set(hardware.BF16_NETS) == set(hardware.CPU_KINDS) == set(DRIFT_BOUND)
    names = {i.name for i in list_models()}
    assert all(nets <= names for nets in hardware.BF16_NETS.values())


@pytest.mark.parametrize(
    "flags, kind",
    [
        ("fpu sse2 avx2 avx512f avx512_bf16 amx_bf16 amx_tile", "amx"),
        ("fpu sse2 avx2 avx512f avx512_bf16", "avx512_bf16"),
        ("fpu sse2 avx2 avx512f", "avx2"),
        ("fpu sse2 avx2", "avx2"),
        ("fp asimd sve bf16", "other"),
    ],
)
def test_cpu_kind_from_the_flags(monkeypatch, flags, kind):
    monkeypatch.setattr(hardware, "_cpu_flags", lambda: set(flags.split()))
    assert hardware.cpu_kind() == kind


def test_cpu_kind_without_cpuinfo_asks_torch(monkeypatch):
    monkeypatch.setattr(hardware, "_cpu_flags", lambda: None)
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX512")
    assert hardware.cpu_kind() == "avx2"  # AVX-512 alone says nothing of bf16
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "DEFAULT")
    assert hardware.cpu_kind() == "other"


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
