"""fit(): train one registry model on in-memory windows, deterministically and resumably.

The pieces it assembles live beside it: :mod:`~brakedist.train.batches` (windows and
samplers), :mod:`~brakedist.train.hardware` (devices and precision),
:mod:`~brakedist.train.callbacks` (curves.csv, the progress bar),
:mod:`~brakedist.train.checkpoint` (atomic, weights-only checkpoints) and
:mod:`~brakedist.train.ddp` (the data-parallel strategy, and its ranks' failures).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch
from lightning.pytorch.callbacks import (
    Callback,
    EarlyStopping,
    LearningRateMonitor,
    ModelCheckpoint,
    ModelSummary,
)
from torch.utils.data import DataLoader

from brakedist.errors import InputError
from brakedist.ranks import is_main_process
from brakedist.train.batches import EpochSeededSampler, EvalBatches, WindowArrays
from brakedist.train.callbacks import (
    CurvesCallback,
    StderrProgressBar,
    quiet_lightning,
    read_curves,
    stderr_is_terminal,
)
from brakedist.train.checkpoint import AtomicCheckpointIO, read_checkpoint
from brakedist.train.config import TrainConfig
from brakedist.train.ddp import run_fit, strategy_for
from brakedist.train.hardware import fp32_head, resolve_precision, trainer_kwargs
from brakedist.train.loggers import check_logger, make_logger
from brakedist.train.module import BrakeRegressor

__all__ = ["FitResult", "ModelSpec", "fit"]


@dataclass(frozen=True)
class FitResult:
    """What ``fit`` produced.

    Attributes:
        best_checkpoint: checkpoint with the lowest validation MAE (out_dir/best.ckpt).
        last_checkpoint: checkpoint after the last epoch (out_dir/last.ckpt).
        curves_csv: learning curves, one row per epoch (out_dir/curves.csv).
        best_val_mae: lowest validation MAE, ft.
        best_epoch: 0-based epoch of ``best_val_mae``.
        epochs_run: epochs completed in total (including those before a resume).
        seconds: wall time of this call.
    """

    best_checkpoint: Path
    last_checkpoint: Path
    curves_csv: Path
    best_val_mae: float
    best_epoch: int
    epochs_run: int
    seconds: float


@dataclass(frozen=True)
class ModelSpec:
    """The network ``fit`` builds: its registry name, the windows it reads, its extras.

    What :class:`~brakedist.train.module.BrakeRegressor` is built from (besides the
    training configuration), and what a checkpoint records of it.

    Attributes:
        name: registry name.
        length: window length L in samples.
        sample_rate: samples per second of the windows.
        norm_mean: per-channel mean of the training windows (3 values, g).
        norm_std: per-channel standard deviation (3 values, g).
        model_kwargs: extra model-factory arguments.
    """

    name: str
    length: int
    sample_rate: float
    norm_mean: Sequence[float]
    norm_std: Sequence[float]
    model_kwargs: dict[str, Any] | None = None


def _check_arrays(name: str, xy: tuple[np.ndarray, np.ndarray], length: int) -> None:
    x, y = xy
    if x.ndim != 3 or x.shape[1] != 3 or x.shape[2] != length:
        raise InputError(f"{name} windows must have shape (N, 3, {length}), got {x.shape}")
    if y.shape != (x.shape[0],):
        raise InputError(f"{name} labels must have shape ({x.shape[0]},), got {y.shape}")
    if len(y) == 0:
        raise InputError(f"{name} set is empty")
    if not (np.isfinite(y).all() and np.isfinite(x).all()):
        raise InputError(f"{name} set holds NaN or infinite values")


def _resume_checkpoint(out: Path, model: ModelSpec) -> str:
    """``out/last.ckpt``, to continue from: there, and of the same model and length."""
    last_path = out / "last.ckpt"
    if not last_path.is_file():
        raise InputError("cannot resume: no last.ckpt in the run folder", file=out)
    meta = read_checkpoint(last_path)["brakedist"]
    if meta["model"] != model.name or int(meta["length"]) != int(model.length):
        raise InputError(
            f"cannot resume: last.ckpt holds {meta['model']} at length {meta['length']}, "
            f"not {model.name} at {model.length}",
            file=last_path,
        )
    return str(last_path)


def _build_module(
    model: ModelSpec, cfg: TrainConfig, train: tuple[np.ndarray, np.ndarray]
) -> tuple[BrakeRegressor, TrainConfig]:
    """The module to train, seeded, and the configuration with its precision resolved."""
    # The checkpoint records the precision trained with, not "auto".
    device = "cuda" if torch.cuda.is_available() else "cpu"
    cfg = replace(cfg, precision=resolve_precision(cfg.precision, model.name, device))
    pl.seed_everything(cfg.seed, workers=True, verbose=False)
    module = BrakeRegressor(
        model.name,
        length=model.length,
        sample_rate=model.sample_rate,
        norm_mean=model.norm_mean,
        norm_std=model.norm_std,
        train_config=cfg.to_dict(),
        model_kwargs=model.model_kwargs,
        # Start every model at the mean predictor: the output bias is the label mean.
        init_bias=float(np.mean(train[1], dtype=np.float64)),
    )
    if cfg.precision == "bf16":
        fp32_head(module.model)
    if module.input_form == "2d":
        # Channels-last convolution weights (oneDNN's blocked kernels), values unchanged:
        # faster in both precisions where measured (docs/training.md, "Precision").
        module = module.to(memory_format=torch.channels_last)
    return module, cfg


def _loaders(
    train_ds: WindowArrays, val_ds: WindowArrays, cfg: TrainConfig
) -> tuple[DataLoader, DataLoader]:
    """The training batches (shuffled per epoch from the seed) and the validation's."""
    per_rank = cfg.batch_size // (cfg.devices * cfg.nodes)
    train_dl = DataLoader(
        train_ds,
        batch_size=None,  # the sampler yields whole batches
        sampler=EpochSeededSampler(len(train_ds), cfg.seed, cfg.batch_size),
        num_workers=cfg.num_workers,
        # Its own generator: the iterator's worker base seed must not draw from the global
        # RNG, which holds the dropout stream.
        generator=torch.Generator().manual_seed(cfg.seed),
    )
    val_dl = DataLoader(
        val_ds, batch_size=None, sampler=EvalBatches(len(val_ds), max(per_rank, 256))
    )
    return train_dl, val_dl


def _callbacks(
    out: Path, cfg: TrainConfig, progress: bool, logger: str | None, extra: Sequence[Callback]
) -> tuple[list[Callback], bool]:
    """The callbacks (curves.csv, checkpoints, ``extra``, and what the settings ask for),
    and whether a progress bar is shown."""
    ckpt_cb = ModelCheckpoint(
        dirpath=out,
        filename="best",
        monitor="val_l1",
        mode="min",
        save_last=True,
        save_top_k=1,
        save_on_train_epoch_end=True,
        enable_version_counter=False,
        auto_insert_metric_name=False,
    )
    cbs: list[Callback] = [CurvesCallback(out / "curves.csv"), ckpt_cb, *extra]
    if cfg.patience > 0:
        cbs.append(EarlyStopping(monitor="val_l1", mode="min", patience=cfg.patience))
    # A bar only on a terminal: piped or logged, its frames are noise. The summary is the
    # plain one, logged to stderr (the rich one Lightning picks prints to stdout).
    bar = progress and stderr_is_terminal()  # read here: a test patches it in this module
    if bar:
        cbs.append(StderrProgressBar())
    if progress:
        cbs.append(ModelSummary())
    if logger is not None:
        cbs.append(LearningRateMonitor(logging_interval="epoch"))
    return cbs, bar


def _trainer_args(
    out: Path,
    cfg: TrainConfig,
    model_name: str,
    cbs: list[Callback],
    bar: bool,
    logger: str | None,
    progress: bool,
    n_val: int,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The Trainer's arguments: ``(device and strategy ones, the rest)``; refused: fewer
    validation windows than processes."""
    common = {
        "max_epochs": cfg.epochs,
        "logger": make_logger(logger, out),
        "callbacks": cbs,
        "plugins": [AtomicCheckpointIO()],
        "enable_progress_bar": bar,
        "enable_model_summary": False,  # the ModelSummary callback above, when progress
        "num_sanity_val_steps": 0,
        "gradient_clip_val": cfg.grad_clip if cfg.grad_clip > 0 else None,
        "default_root_dir": out,
    }
    world = cfg.devices * cfg.nodes
    if world > 1 and n_val < world:
        raise InputError(f"{n_val} validation windows cannot feed {world} processes")
    if cfg.strategy == "ddp_spawn":
        # Spawned processes receive the module's tensors through shared memory; the default
        # file-descriptor passing fails in some containers ("unable to resize file").
        torch.multiprocessing.set_sharing_strategy("file_system")
    kw = trainer_kwargs(cfg, model_name)
    if "strategy" in kw:
        kw["strategy"] = strategy_for(cfg, kw["strategy"], quiet=not progress)
    return kw, common


def _fit_result(out: Path, hist: list[dict], t0: float) -> FitResult:
    """The result from the epochs' rows: the best is the lowest validation MAE (NaN last)."""
    if not hist:
        raise InputError("training ran no epoch", file=out)
    vals = [r["val_l1"] for r in hist]
    best_epoch = int(min(range(len(vals)), key=lambda i: (math.isnan(vals[i]), vals[i])))
    return FitResult(
        best_checkpoint=out / "best.ckpt",
        last_checkpoint=out / "last.ckpt",
        curves_csv=out / "curves.csv",
        best_val_mae=float(vals[best_epoch]),
        best_epoch=int(hist[best_epoch]["epoch"]),
        epochs_run=len(hist),
        seconds=time.perf_counter() - t0,
    )


def fit(
    model: ModelSpec,
    train: tuple[np.ndarray, np.ndarray],
    val: tuple[np.ndarray, np.ndarray],
    cfg: TrainConfig,
    out_dir: str | os.PathLike,
    *,
    resume: bool = False,
    progress: bool = True,
    callbacks: Sequence[Callback] = (),
    logger: str | None = None,
) -> FitResult:
    """Train ``model`` on raw windows and keep the best model on validation MAE.

    Randomness is a function of ``(cfg.seed, epoch)`` only (initialisation from the seed,
    shuffling from ``seed + epoch``, dropout reseeded at each epoch start), so the same
    inputs give the same curves, and ``resume=True`` continues an interrupted run from
    ``out_dir/last.ckpt`` to the same final metrics as an uninterrupted run.

    Args:
        model: the network to build (name, window length and rate, normalisation).
        train: ``(x, y)``: ``(N, 3, L)`` float32 raw windows in g and ``(N,)`` labels in ft.
        val: the validation set, same form (split by session for honest selection).
        cfg: training configuration.
        out_dir: folder for best.ckpt, last.ckpt and curves.csv (created).
        resume: continue from ``out_dir/last.ckpt`` (an InputError if it is missing).
        progress: show Lightning's info lines and model summary (on stderr), and a
            progress bar when stderr is a terminal (on stderr: stdout is for results).
            Only rank 0 of a distributed training shows them.
        callbacks: extra Lightning callbacks (tests use one to simulate an interruption).
        logger: a Lightning logger writing under ``out_dir`` (``csv``, ``tensorboard``,
            ``mlflow``: see :mod:`brakedist.train.loggers`), or None (curves.csv only).

    Under a distributed launch (torchrun, SLURM, or Lightning's ``ddp`` launcher: see
    :mod:`brakedist.ranks`) every rank calls ``fit`` alike; only rank 0 writes to
    ``out_dir``, and every rank returns once all of them are done.

    Returns:
        A ``FitResult``.

    Raises:
        InputError: bad arrays, unknown model, ``resume`` without a last checkpoint, a
            logger that is unknown or not installed, or settings that disagree with the
            launcher that started the ranks.
        PeerFailure: another rank of a distributed training failed or could not be
            reached (:func:`brakedist.train.ddp.run_fit`).
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    main = is_main_process()
    progress = progress and main
    check_logger(logger)
    _check_arrays("training", train, model.length)
    _check_arrays("validation", val, model.length)
    ckpt_path = _resume_checkpoint(out, model) if resume else None
    if main:  # rank 0 owns the folder; under torchrun the others may start before it
        out.mkdir(parents=True, exist_ok=True)
    module, cfg = _build_module(model, cfg, train)
    # Held once, indexed a batch at a time: no per-epoch re-read, no per-window collate.
    train_ds, val_ds = WindowArrays(train), WindowArrays(val)
    train_dl, val_dl = _loaders(train_ds, val_ds, cfg)
    cbs, bar = _callbacks(out, cfg, progress, logger, callbacks)
    kw, common = _trainer_args(out, cfg, model.name, cbs, bar, logger, progress, len(val_ds))
    with quiet_lightning(not progress):
        trainer = pl.Trainer(**kw, **common)
        run_fit(trainer, module, train_dl, val_dl, ckpt_path=ckpt_path)
    # Rank 0 from curves.csv, not the module: under ddp_spawn this process's module never
    # trained. The other ranks read no run file (on several machines it may not be theirs).
    if main:
        curves = out / "curves.csv"
        hist = read_curves(curves) if curves.is_file() else []
    else:
        hist = list(module.history)
    return _fit_result(out, hist, t0)
