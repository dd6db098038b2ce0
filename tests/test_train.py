"""Training: presets, fit() on a tiny synthetic regression, checkpoints, determinism, resume."""

from __future__ import annotations

import csv
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
import torch

from brakedist.errors import InputError
from brakedist.train import (
    AtomicCheckpointIO,
    BrakeRegressor,
    ModelSpec,
    TrainConfig,
    fit,
    load_checkpoint,
    predict,
    presets,
)
from brakedist.train.batches import EpochSeededSampler

SR = 25_000.0
L = 2048


def _make(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Windows holding a tone whose frequency (200-400 Hz) sets the label (20-40 ft)."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(200.0, 400.0, n)
    t = np.arange(L) / SR
    phase = rng.uniform(0, 2 * np.pi, (n, 3, 1))
    x = 0.5 * np.sin(2 * np.pi * f[:, None, None] * t + phase)
    x = x + 0.05 * rng.standard_normal(x.shape) + np.array([0.0, 0.1, -0.2])[None, :, None]
    return x.astype(np.float32), (f / 10.0).astype(np.float32)


@pytest.fixture(scope="module")
def data():
    tr, va = _make(64, 0), _make(32, 1)
    mean = tr[0].mean(axis=(0, 2))
    std = tr[0].std(axis=(0, 2))
    return tr, va, mean.tolist(), std.tolist()


def _fit(data, out, model="specnet", cfg=None, **kw):
    tr, va, mean, std = data
    cfg = cfg or TrainConfig.from_preset("quick", epochs=4, scheduler="cosine")
    spec = ModelSpec(model, length=L, sample_rate=SR, norm_mean=mean, norm_std=std)
    return fit(spec, tr, va, cfg, out, progress=False, **kw)


def _curves(path: Path) -> list[dict[str, float]]:
    with open(path) as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def run(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    return _fit(data, out)


# -- config --------------------------------------------------------------------------------


def test_presets():
    p = presets()
    assert {"paper", "default", "quick"} <= set(p)
    paper = p["paper"]
    assert (paper.optimizer, paper.lr, paper.momentum) == ("sgd", 5e-6, 0.9)
    assert (paper.epochs, paper.batch_size, paper.scheduler) == (100, 32, "none")
    cfg = TrainConfig.from_preset("quick", lr=1e-2)
    assert cfg.lr == 1e-2 and cfg.preset == "quick"
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(InputError, match="paper"):
        TrainConfig.from_preset("nope")
    with pytest.raises(InputError):
        TrainConfig.from_preset("quick", learning_rate=1.0)
    with pytest.raises(InputError):
        TrainConfig(optimizer="adam")


def test_sampler_depends_on_seed_and_epoch_only():
    s = EpochSeededSampler(50, seed=3, batch_size=8)
    a = list(s)
    s.set_epoch(1)
    b = list(s)
    torch.manual_seed(123)  # the global RNG must not matter
    s.set_epoch(0)
    assert list(s) == a and a != b and sorted(sum(a, [])) == list(range(50))
    assert [len(x) for x in a] == [8] * 6 + [2]  # whole batches, the last one short


# -- fit -----------------------------------------------------------------------------------


def test_fit_learns_and_writes_curves(run):
    rows = _curves(run.curves_csv)
    assert [int(r["epoch"]) for r in rows] == [0, 1, 2, 3]
    assert rows[-1]["train_l1"] < rows[0]["train_l1"]
    assert rows[-1]["val_l1"] < rows[0]["val_l1"]
    assert rows[0]["lr"] == pytest.approx(3e-3) and rows[1]["lr"] < rows[0]["lr"]
    assert run.epochs_run == 4 and 0 <= run.best_epoch < 4
    assert run.best_val_mae == pytest.approx(min(r["val_l1"] for r in rows))
    assert run.best_checkpoint.is_file() and run.last_checkpoint.is_file()


def test_no_temp_files_left(run):
    names = sorted(p.name for p in run.curves_csv.parent.iterdir())
    assert names == ["best.ckpt", "curves.csv", "last.ckpt"]


def test_checkpoint_holds_config_and_contract(run, data):
    ckpt = torch.load(run.best_checkpoint, map_location="cpu", weights_only=False)
    meta = ckpt["brakedist"]
    assert meta["model"] == "specnet" and meta["length"] == L
    cfg = TrainConfig.from_preset("quick", epochs=4, scheduler="cosine")
    # "auto" precision is saved as the one trained with (fp32 for specnet on a CPU).
    assert meta["train_config"] == {**cfg.to_dict(), "precision": "32"}
    c = meta["contract"]
    assert c["sample_rate"] == SR and c["window_length"] == L
    assert c["channels"] == ["ax_g", "ay_g", "az_g"] and c["input_form"] == "1d"
    assert c["norm_mean"] == pytest.approx(data[2]) and c["norm_std"] == pytest.approx(data[3])


def test_load_and_predict_reproduce(run, data):
    _, va, mean, std = data
    module, meta = load_checkpoint(run.best_checkpoint)
    assert isinstance(module, BrakeRegressor) and not module.training
    pred = predict(module, va[0], batch_size=10)
    assert pred.shape == (32,) and pred.dtype == np.float32
    # The saved best model is the one validated: its MAE on raw windows is best_val_mae.
    assert np.abs(pred - va[1]).mean() == pytest.approx(run.best_val_mae, rel=1e-5)
    # predict() on raw windows == the inner model on manually normalised windows.
    x = torch.from_numpy(va[0])
    xn = (x - torch.tensor(mean)[None, :, None]) / torch.tensor(std)[None, :, None]
    with torch.no_grad():
        ref = module.model(xn.float()).numpy()
    np.testing.assert_allclose(pred, ref, rtol=1e-5, atol=1e-4)
    with pytest.raises(InputError):
        predict(module, va[0][:, :2])


def test_load_rejects_foreign_files(tmp_path):
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="junk.ckpt"):
        load_checkpoint(junk)
    other = tmp_path / "other.ckpt"
    torch.save({"state_dict": {}}, other)
    with pytest.raises(InputError, match="not a brakedist checkpoint"):
        load_checkpoint(other)
    with pytest.raises(InputError):
        load_checkpoint(tmp_path / "missing.ckpt")


def test_atomic_save_keeps_old_file_on_failure(tmp_path):
    io = AtomicCheckpointIO()
    path = tmp_path / "x.ckpt"
    io.save_checkpoint({"a": 1}, path)
    with pytest.raises(Exception):  # noqa: B017 - a lambda cannot be pickled
        io.save_checkpoint({"a": lambda: 0}, path)
    assert torch.load(path, weights_only=False) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["x.ckpt"]


def test_same_seed_same_curves(run, data, tmp_path):
    again = _fit(data, tmp_path / "again")
    assert _curves(again.curves_csv) == _curves(run.curves_csv)


class _Interrupt(pl.Callback):
    """Simulates a crash at the start of epoch ``at`` (after epoch at-1 was checkpointed)."""

    def __init__(self, at: int):
        self.at = at

    def on_train_epoch_start(self, trainer, pl_module):
        if trainer.current_epoch == self.at:
            raise RuntimeError("simulated interruption")


def test_resume_equals_uninterrupted(run, data, tmp_path):
    out = tmp_path / "resumed"
    with pytest.raises(RuntimeError, match="simulated"):
        _fit(data, out, callbacks=[_Interrupt(2)])
    assert len(_curves(out / "curves.csv")) == 2
    res = _fit(data, out, resume=True)
    assert _curves(res.curves_csv) == _curves(run.curves_csv)
    assert res.best_val_mae == run.best_val_mae and res.epochs_run == 4


def test_resume_needs_last_checkpoint(data, tmp_path):
    with pytest.raises(InputError, match="last.ckpt"):
        _fit(data, tmp_path / "empty", resume=True)


@pytest.mark.parametrize("model", ["linear", "resnet1d", "resnet1d_gap", "physnet"])
def test_fit_other_models(data, tmp_path, model):
    cfg = TrainConfig.from_preset("quick", epochs=1)
    res = _fit(data, tmp_path, model=model, cfg=cfg)
    assert res.epochs_run == 1 and np.isfinite(res.best_val_mae)
    # Output bias at the label mean: after one epoch no model is far from the mean
    # predictor on the same validation windows (a model off by the labels' scale is).
    (_, y_tr), (_, y_va) = data[0], data[1]
    mean_predictor = float(np.abs(y_va - y_tr.mean()).mean())
    assert res.best_val_mae < 1.5 * mean_predictor, (res.best_val_mae, mean_predictor)


def test_reseed_draws_as_torch_manual_seed_does():
    """The per-batch reseed (CPU generator only, while CUDA is not initialised) gives the
    draws torch.manual_seed gives, dropout's included."""
    from brakedist.train.module import _reseed

    torch.manual_seed(123)
    a = (torch.rand(7), torch.nn.functional.dropout(torch.ones(64), 0.5))
    torch.manual_seed(999)
    _reseed(123)
    b = (torch.rand(7), torch.nn.functional.dropout(torch.ones(64), 0.5))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
