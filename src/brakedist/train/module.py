"""LightningModule wrapping a registry model: normalisation inside, L1 loss, exact epoch MAE."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import lightning.pytorch as pl
import torch
import torch.nn.functional as F
from torchmetrics import MeanAbsoluteError

from brakedist.data.layout import CHANNELS
from brakedist.modelfile import META_KEY
from brakedist.models.registry import _entry, create_model
from brakedist.train.config import TrainConfig


def _mix(*ints: int) -> int:
    """A 63-bit seed from a tuple of ints (distinct tuples give distinct seeds in practice)."""
    h = 0x9E3779B97F4A7C15
    for i in ints:
        h = (h ^ (int(i) & 0xFFFFFFFFFFFFFFFF)) * 0x100000001B3 & 0xFFFFFFFFFFFFFFFF
    return h & 0x7FFFFFFFFFFFFFFF


def _reseed(seed: int) -> None:
    """``torch.manual_seed`` for the generators a training step draws from, without its
    cost where CUDA is not initialised: there ``torch.manual_seed`` also queues a lazy seed
    for CUDA, XPU and MTIA, each with a formatted stack trace, which under Lightning's deep
    stack took 3.5 ms a step (cProfile of a linear run: a third of its wall time). The CPU
    generator gets the same seed, so CPU runs are bit-identical to before; on a GPU (CUDA
    initialised by then) every GPU is seeded as ``torch.manual_seed`` does."""
    torch.default_generator.manual_seed(seed)
    if torch.cuda.is_initialized():
        torch.cuda.manual_seed_all(seed)


class BrakeRegressor(pl.LightningModule):
    """A registry model plus its input normalisation, trained with L1 loss.

    ``forward`` takes RAW windows ``(B, 3, L)`` in g and returns ``(B,)`` ft: the
    per-channel normalisation is held as buffers (``norm_mean``, ``norm_std``, shape
    ``(3,)``), so a checkpoint carries everything needed to predict on raw data.

    Metrics are exact per-window means over each epoch (not means of batch means), summed
    across processes under DDP (torchmetrics): ``train_l1`` (running, train mode) and
    ``val_l1`` (validation MAE, ft).

    Args:
        model_name: registry name.
        length: window length in samples.
        sample_rate: samples per second of the windows.
        norm_mean: per-channel mean of the training windows, g (3 values).
        norm_std: per-channel standard deviation, g (3 values).
        train_config: ``TrainConfig.to_dict()``.
        model_kwargs: extra arguments for the model factory.
        init_bias: initial output bias of the model, ft (the training-label mean).
    """

    def __init__(
        self,
        model_name: str,
        length: int,
        sample_rate: float,
        norm_mean: Sequence[float],
        norm_std: Sequence[float],
        train_config: dict[str, Any] | None = None,
        model_kwargs: dict[str, Any] | None = None,
        init_bias: float = 0.0,
    ):
        super().__init__()
        norm_mean = [float(v) for v in norm_mean]
        norm_std = [float(v) for v in norm_std]
        if len(norm_mean) != 3 or len(norm_std) != 3 or min(norm_std) <= 0:
            raise ValueError("norm_mean and norm_std need 3 values each, std > 0")
        train_config = TrainConfig().to_dict() if train_config is None else dict(train_config)
        model_kwargs = dict(model_kwargs or {})
        self.save_hyperparameters(
            {
                "model_name": model_name,
                "length": int(length),
                "sample_rate": float(sample_rate),
                "norm_mean": norm_mean,
                "norm_std": norm_std,
                "train_config": train_config,
                "model_kwargs": model_kwargs,
                "init_bias": float(init_bias),
            }
        )
        self.cfg = TrainConfig.from_dict(train_config)
        self.model_name, self.length, self.sample_rate = model_name, int(length), float(sample_rate)
        self.model_kwargs = model_kwargs
        entry = _entry(model_name)
        self.input_form, self.length_agnostic = entry.input_form, entry.length_agnostic
        # Every factory takes (length, sample_rate, **kw): spectral models place bins in Hz.
        self.model = create_model(
            model_name, self.length, self.sample_rate, init_bias=float(init_bias), **model_kwargs
        )
        self.register_buffer("norm_mean", torch.tensor(norm_mean, dtype=torch.float32))
        self.register_buffer("norm_std", torch.tensor(norm_std, dtype=torch.float32))
        # Learning curves (one dict per epoch), kept in the checkpoint so resume continues them.
        self.history: list[dict[str, float]] = []
        # Exact epoch MAEs, summed across processes (states are not saved in checkpoints).
        self.train_mae = MeanAbsoluteError()
        self.val_mae = MeanAbsoluteError()

    # -- forward and steps ---------------------------------------------------------------

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (B, 3, L) raw g -> normalised per channel -> (B,) ft
        x = (x - self.norm_mean[None, :, None]) / self.norm_std[None, :, None]
        return self.model(x)

    def epoch_mae(self, stage: str) -> float:
        """Mean absolute error (ft) over the windows seen so far this epoch, all processes.

        The sum of absolute errors and the window count are torchmetrics states reduced
        by sum across processes, so under DDP this is the exact per-window MAE of the whole
        epoch, as one process would report it (not a mean of per-process means). Under DDP
        every process must call it (it is a collective).

        Args:
            stage: ``"train"`` or ``"val"``.

        Returns:
            The MAE, or NaN if no window was seen.
        """
        metric = self.train_mae if stage == "train" else self.val_mae
        # The states reduced here rather than by metric.compute(): a process that saw no
        # window (a tiny validation set split over processes) must join the reduction too.
        t = torch.stack([metric.sum_abs_error.double().sum(), metric.total.double().sum()])
        trainer = self._trainer
        if trainer is not None and trainer.world_size > 1:
            t = trainer.strategy.reduce(t, reduce_op="sum")
        total, n = float(t[0]), float(t[1])
        return total / n if n else float("nan")

    def training_step(self, batch: tuple[torch.Tensor, torch.Tensor], batch_idx: int):
        x, y = batch
        # The loss in fp32 whatever autocast made of the network's output.
        pred = self(x).float()
        loss = F.l1_loss(pred, y)
        self.train_mae.update(pred.detach(), y)
        return loss

    def validation_step(self, batch: tuple[torch.Tensor, torch.Tensor], batch_idx: int):
        x, y = batch
        self.val_mae.update(self(x).float(), y)

    def on_train_epoch_start(self) -> None:
        # Dropout's randomness is a function of (seed, epoch) only, so a resumed run draws
        # the same masks as an uninterrupted one (Lightning does not restore the global RNG).
        _reseed(self.cfg.seed + self.current_epoch)
        self.train_mae.reset()

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        # Reseed per batch too: creating a DataLoader iterator draws from the global RNG,
        # and Lightning creates it at different points in a fresh and a resumed run.
        _reseed(_mix(self.cfg.seed, self.current_epoch, batch_idx))

    def on_train_epoch_end(self) -> None:
        # Already summed over processes; sync_dist averages identical values (no change).
        self.log("train_l1", self.epoch_mae("train"), sync_dist=True)

    def on_validation_epoch_start(self) -> None:
        self.val_mae.reset()

    def on_validation_epoch_end(self) -> None:
        self.log("val_l1", self.epoch_mae("val"), sync_dist=True)

    # -- optimisation --------------------------------------------------------------------

    def configure_optimizers(self):
        cfg = self.cfg
        if cfg.optimizer == "sgd":
            opt = torch.optim.SGD(
                self.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay
            )
        else:
            opt = torch.optim.AdamW(self.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        if cfg.scheduler == "cosine":
            sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs)
            return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}
        return opt

    # -- checkpoint metadata -------------------------------------------------------------

    def contract(self) -> dict[str, Any]:
        """The input contract a caller must meet: rate, length, channels, normalisation."""
        return {
            "sample_rate": self.sample_rate,
            "window_length": self.length,
            "channels": list(CHANNELS),
            "units": "g",
            "input_form": self.input_form,
            "length_agnostic": self.length_agnostic,
            "norm_mean": self.norm_mean.tolist(),
            "norm_std": self.norm_std.tolist(),
        }

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint[META_KEY] = {
            "model": self.model_name,
            "model_kwargs": dict(self.model_kwargs),
            "length": self.length,
            "train_config": self.cfg.to_dict(),
            "contract": self.contract(),
            "curves": [dict(r) for r in self.history],
        }

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self.history = [dict(r) for r in checkpoint.get(META_KEY, {}).get("curves", [])]
