"""fit(): train one registry model on in-memory windows, deterministically and resumably."""

from __future__ import annotations

import csv
import io
import logging
import math
import os
import sys
import time
import types
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, redirect_stdout
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch
import torch.nn.functional as F
from lightning.pytorch.callbacks import (
    Callback,
    EarlyStopping,
    ModelCheckpoint,
    ModelSummary,
    TQDMProgressBar,
)
from torch.utils.data import DataLoader, Dataset, Sampler

from brakedist.errors import InputError
from brakedist.io import write_text_atomic
from brakedist.train.checkpoint import AtomicCheckpointIO, read_checkpoint
from brakedist.train.config import TrainConfig
from brakedist.train.module import BrakeRegressor

CURVE_FIELDS = ("epoch", "train_l1", "val_l1", "lr")

# bf16 autocast pays on a CPU with AMX / AVX512-BF16 only for some models (measured by
# benchmarks/bench_train.py on this project's 2-core Xeon; see README "Training speed").
_BF16_ON_CPU = frozenset({"resnet2d"})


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


def _rank_world() -> tuple[int, int]:
    """This process's rank and the number of processes (0, 1 outside DDP)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


class EpochSeededSampler(Sampler[list[int]]):
    """Batches of a random permutation drawn from a generator seeded with ``seed + epoch``.

    The order of epoch ``e`` depends only on ``(seed, e)``, never on the global RNG, so a
    resumed run sees the same batches as an uninterrupted one. Lightning calls
    ``set_epoch`` before each training epoch. It yields whole batches of indices (one
    fancy-index gather per batch, no per-window fetch and collate).

    Under DDP (read when iterated, so it works for spawned processes) process ``r`` of
    ``w`` takes the windows of each global batch at positions ``r, r + w, ...``: the
    processes' batches together are exactly the one-process batch, so with the gradients
    averaged the optimisation is that of one process (up to float summation order, and
    BatchNorm statistics, which are per process on CPU). Every process runs the same
    number of steps (DDP needs it); a permutation tail that cannot be split evenly
    (fewer than ``w`` windows) is dropped, and so is a last batch of one window per
    process (BatchNorm cannot train on it).

    Args:
        n: dataset size.
        seed: base seed.
        batch_size: global batch size (a multiple of the number of processes).
    """

    def __init__(self, n: int, seed: int, batch_size: int = 1):
        self.n, self.seed, self.epoch = int(n), int(seed), 0
        self.batch_size = int(batch_size)

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose permutation ``__iter__`` yields.

        Args:
            epoch: 0-based epoch.
        """
        self.epoch = int(epoch)

    def _bounds(self) -> list[tuple[int, int]]:
        _, w = _rank_world()
        stop = self.n - self.n % w
        out = [(a, min(a + self.batch_size, stop)) for a in range(0, stop, self.batch_size)]
        if len(out) > 1 and out[-1][1] - out[-1][0] == w < self.batch_size:
            out.pop()
        return out

    def __iter__(self) -> Iterator[list[int]]:
        r, w = _rank_world()
        g = torch.Generator().manual_seed(self.seed + self.epoch)
        perm = torch.randperm(self.n, generator=g)
        for a, b in self._bounds():
            yield perm[a + r : b : w].tolist()

    def __len__(self) -> int:
        return len(self._bounds())


class _EvalBatches(Sampler[list[int]]):
    """Consecutive batches for evaluation; process ``r`` of ``w`` takes the ``r``-th slice.

    No window is repeated or dropped (unlike ``DistributedSampler``, which pads), so the
    metrics summed across processes are exactly those of one process. Every process gets
    at least one batch when there are at least ``w`` windows (Lightning requires it).
    """

    def __init__(self, n: int, batch_size: int):
        self.n, self.batch_size = int(n), int(batch_size)

    def _mine(self) -> tuple[range, int]:
        r, w = _rank_world()
        lo, hi = r * self.n // w, (r + 1) * self.n // w
        return range(lo, hi, self.batch_size), hi

    def __iter__(self) -> Iterator[list[int]]:
        starts, hi = self._mine()
        for a in starts:
            yield list(range(a, min(a + self.batch_size, hi)))

    def __len__(self) -> int:
        return len(self._mine()[0])


class _Windows(Dataset):
    """Windows and labels held once in memory; indexed by a whole batch of indices.

    Held as numpy arrays (no copy when they already are contiguous float32, as ``gather``
    returns them): ``ddp_spawn`` pickles them by value, where torch tensors would go
    through shared memory that small ``/dev/shm`` mounts (containers) refuse.
    """

    def __init__(self, xy: tuple[np.ndarray, np.ndarray]):
        self.x = np.ascontiguousarray(xy[0], dtype=np.float32)
        self.y = np.ascontiguousarray(xy[1], dtype=np.float32)

    def __len__(self) -> int:
        return len(self.y)

    def __getitem__(self, idx: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.from_numpy(self.x[idx]), torch.from_numpy(self.y[idx])


def write_csv_atomic(path: Path, rows: Sequence[dict[str, Any]], fields: Sequence[str]) -> None:
    """Write ``rows`` as CSV atomically (see :func:`brakedist.io.write_text_atomic`).

    Args:
        path: destination.
        rows: dicts keyed by ``fields``.
        fields: column order.
    """
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fields), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: r[k] for k in fields})
    write_text_atomic(path, buf.getvalue())


class _Curves(Callback):
    """Appends one row per epoch to the module's history and rewrites curves.csv.

    It is not a monitoring callback, so it runs before ModelCheckpoint's epoch-end save:
    the checkpoint written for epoch ``e`` already holds row ``e``.
    """

    def __init__(self, path: Path):
        self.path = path
        self._lr = float("nan")

    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: BrakeRegressor) -> None:
        # Read here: Lightning steps epoch-interval schedulers after the last batch, before
        # the epoch-end hooks.
        self._lr = float(trainer.optimizers[0].param_groups[0]["lr"])

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: BrakeRegressor) -> None:
        lr = self._lr
        row = {
            "epoch": int(trainer.current_epoch),
            "train_l1": pl_module.epoch_mae("train"),
            "val_l1": pl_module.epoch_mae("val"),
            "lr": lr,
        }
        # Drop any rows from a previous, longer run of the same epochs (re-run after resume).
        pl_module.history = [r for r in pl_module.history if r["epoch"] < row["epoch"]] + [row]
        if trainer.is_global_zero:
            write_csv_atomic(self.path, pl_module.history, CURVE_FIELDS)


class _StderrProgressBar(TQDMProgressBar):
    """Lightning's tqdm bar, drawn on stderr.

    Lightning's bar writes to stdout, so ``brakedist train ... | jq`` would read bar frames
    mixed with the results; stdout carries results only. Each bar is built while stdout
    points at stderr, which is where tqdm then keeps writing.
    """

    def init_sanity_tqdm(self):
        with redirect_stdout(sys.stderr):
            return super().init_sanity_tqdm()

    def init_train_tqdm(self):
        with redirect_stdout(sys.stderr):
            return super().init_train_tqdm()

    def init_validation_tqdm(self):
        with redirect_stdout(sys.stderr):
            return super().init_validation_tqdm()

    def init_predict_tqdm(self):
        with redirect_stdout(sys.stderr):
            return super().init_predict_tqdm()

    def init_test_tqdm(self):
        with redirect_stdout(sys.stderr):
            return super().init_test_tqdm()


def _stderr_is_terminal() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # replaced or closed stream
        return False


def resolve_precision(precision: str, model_name: str, device: str) -> str:
    """The precision to train with: ``"32"`` or ``"bf16"``.

    Args:
        precision: ``"32"``, ``"bf16"`` or ``"auto"`` (per model and device, as measured).
        model_name: registry name.
        device: ``"cpu"`` or ``"cuda"``.

    Returns:
        ``"32"`` or ``"bf16"``.
    """
    if precision != "auto":
        return precision
    if device == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "32"
    return "bf16" if model_name in _BF16_ON_CPU and _cpu_has_bf16() else "32"


def _cpu_has_bf16() -> bool:
    """Whether this CPU has native bf16 matrix units (AMX or AVX512-BF16)."""
    cap = torch.backends.cpu.get_cpu_capability()
    if cap in ("AVX512_BF16", "AMX"):  # not every torch build reports these
        return True
    try:
        with open("/proc/cpuinfo") as f:
            flags = f.read(65536)
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def trainer_kwargs(cfg: TrainConfig, model_name: str) -> dict[str, Any]:
    """The Trainer's accelerator, devices, strategy, precision and determinism for ``cfg``.

    ``accelerator="auto"``: a GPU where one is visible (CUDA path unverified on a GPU in
    this project: see README), else the CPU. Deterministic kernels: required on CPU;
    on CUDA ``warn`` (``torch.use_deterministic_algorithms(True, warn_only=True)``), as
    some CUDA kernels have no deterministic version. Several devices: our own samplers
    shard the data (``use_distributed_sampler=False``), and on GPUs BatchNorm statistics are
    synchronised (``SyncBatchNorm``, CUDA only), so N devices train as one.

    Args:
        cfg: the training configuration.
        model_name: registry name (the automatic precision depends on it).

    Returns:
        Keyword arguments for ``lightning.pytorch.Trainer``.
    """
    cuda = torch.cuda.is_available()
    prec = resolve_precision(cfg.precision, model_name, "cuda" if cuda else "cpu")
    kw: dict[str, Any] = {
        "accelerator": "auto",
        "devices": cfg.devices,
        "num_nodes": cfg.nodes,
        "precision": "bf16-mixed" if prec == "bf16" else "32-true",
        "deterministic": "warn" if cuda else True,
        "use_distributed_sampler": False,
    }
    world = cfg.devices * cfg.nodes
    if world > 1 or cfg.strategy != "auto":
        kw["strategy"] = cfg.strategy
        kw["sync_batchnorm"] = cuda and world > 1
    return kw


def _fp32_linear(self: torch.nn.Linear, x: torch.Tensor) -> torch.Tensor:
    with torch.autocast(x.device.type, enabled=False):
        return F.linear(x.float(), self.weight, self.bias)


def _fp32_head(model: torch.nn.Module) -> None:
    """Run the model's output layer (``fc`` or ``head``) in fp32 under bf16 autocast.

    The head's bias holds the label mean (~30 ft), where bf16 steps by 0.125 ft: in bf16
    every prediction, hence the loss and the validation MAE, would be rounded to that grid.
    Patched on this instance only, for training (the saved weights and a loaded model are
    unchanged; inference runs in fp32).
    """
    head = getattr(model, "fc", None)
    if not isinstance(head, torch.nn.Linear):
        head = getattr(model, "head", None)
    if isinstance(head, torch.nn.Linear):
        head.forward = types.MethodType(_fp32_linear, head)


def read_curves(path: Path) -> list[dict[str, float]]:
    """The rows of a curves.csv as dicts of floats (``epoch`` as int).

    Args:
        path: curves.csv written by ``fit``.
    """
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [{k: int(v) if k == "epoch" else float(v) for k, v in r.items()} for r in rows]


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


@contextmanager
def _quiet_lightning(quiet: bool) -> Iterator[None]:
    """Silence Lightning's info lines ("GPU available", "max_epochs reached") when quiet."""
    names = ("lightning.pytorch", "lightning.fabric")
    old = [logging.getLogger(n).level for n in names]
    if quiet:
        for n in names:
            logging.getLogger(n).setLevel(logging.WARNING)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", ".*does not have many workers.*")
            warnings.filterwarnings("ignore", ".*exists and is not empty.*")
            warnings.filterwarnings("ignore", ".*LeafSpec.*")  # torch 2.13 vs lightning 2.6
            yield
    finally:
        for n, lvl in zip(names, old, strict=True):
            logging.getLogger(n).setLevel(lvl)


def fit(
    model_name: str,
    train: tuple[np.ndarray, np.ndarray],
    val: tuple[np.ndarray, np.ndarray],
    cfg: TrainConfig,
    out_dir: str | os.PathLike,
    *,
    length: int,
    sample_rate: float,
    norm_mean: Sequence[float],
    norm_std: Sequence[float],
    model_kwargs: dict[str, Any] | None = None,
    resume: bool = False,
    progress: bool = True,
    callbacks: Sequence[Callback] = (),
) -> FitResult:
    """Train ``model_name`` on raw windows and keep the best model on validation MAE.

    Randomness is a function of ``(cfg.seed, epoch)`` only (initialisation from the seed,
    shuffling from ``seed + epoch``, dropout reseeded at each epoch start), so the same
    inputs give the same curves, and ``resume=True`` continues an interrupted run from
    ``out_dir/last.ckpt`` to the same final metrics as an uninterrupted run.

    Args:
        model_name: registry name.
        train: ``(x, y)``: ``(N, 3, L)`` float32 raw windows in g and ``(N,)`` labels in ft.
        val: the validation set, same form (split by session for honest selection).
        cfg: training configuration.
        out_dir: folder for best.ckpt, last.ckpt and curves.csv (created).
        length: window length L in samples.
        sample_rate: samples per second of the windows.
        norm_mean: per-channel mean of the training windows (3 values, g).
        norm_std: per-channel standard deviation (3 values, g).
        model_kwargs: extra model-factory arguments.
        resume: continue from ``out_dir/last.ckpt`` (an InputError if it is missing).
        progress: show Lightning's info lines and model summary (on stderr), and a
            progress bar when stderr is a terminal (on stderr: stdout is for results).
        callbacks: extra Lightning callbacks (tests use one to simulate an interruption).

    Returns:
        A ``FitResult``.

    Raises:
        InputError: bad arrays, unknown model, or ``resume`` without a last checkpoint.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    _check_arrays("training", train, length)
    _check_arrays("validation", val, length)
    best_path, last_path, curves_path = out / "best.ckpt", out / "last.ckpt", out / "curves.csv"
    ckpt_path = None
    if resume:
        if not last_path.is_file():
            raise InputError("cannot resume: no last.ckpt in the run folder", file=out)
        meta = read_checkpoint(last_path)["brakedist"]
        if meta["model"] != model_name or int(meta["length"]) != int(length):
            raise InputError(
                f"cannot resume: last.ckpt holds {meta['model']} at length {meta['length']}, "
                f"not {model_name} at {length}",
                file=last_path,
            )
        ckpt_path = str(last_path)
    out.mkdir(parents=True, exist_ok=True)

    # The checkpoint records the precision trained with, not "auto".
    device = "cuda" if torch.cuda.is_available() else "cpu"
    cfg = replace(cfg, precision=resolve_precision(cfg.precision, model_name, device))
    pl.seed_everything(cfg.seed, workers=True, verbose=False)
    module = BrakeRegressor(
        model_name,
        length=length,
        sample_rate=sample_rate,
        norm_mean=norm_mean,
        norm_std=norm_std,
        train_config=cfg.to_dict(),
        model_kwargs=model_kwargs,
        # Start every model at the mean predictor: the output bias is the label mean.
        init_bias=float(np.mean(train[1], dtype=np.float64)),
    )
    if cfg.precision == "bf16":
        _fp32_head(module.model)
    if module.input_form == "2d":
        # Channels-last convolution weights: 1.45x faster in bf16 on this CPU (oneDNN's
        # blocked kernels), measured by benchmarks/bench_train.py; values are unchanged.
        module = module.to(memory_format=torch.channels_last)

    # Held once, indexed a batch at a time: no per-epoch re-read, no per-window collate.
    train_ds, val_ds = _Windows(train), _Windows(val)
    world = cfg.devices * cfg.nodes
    per_rank = cfg.batch_size // world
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
        val_ds, batch_size=None, sampler=_EvalBatches(len(val_ds), max(per_rank, 256))
    )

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
    cbs: list[Callback] = [_Curves(curves_path), ckpt_cb, *callbacks]
    if cfg.patience > 0:
        cbs.append(EarlyStopping(monitor="val_l1", mode="min", patience=cfg.patience))
    # A bar only on a terminal: piped or logged, its frames are noise. The summary is the
    # plain one, logged to stderr (the rich one Lightning picks prints to stdout).
    bar = progress and _stderr_is_terminal()
    if bar:
        cbs.append(_StderrProgressBar())
    if progress:
        cbs.append(ModelSummary())
    common = {
        "max_epochs": cfg.epochs,
        "logger": False,
        "callbacks": cbs,
        "plugins": [AtomicCheckpointIO()],
        "enable_progress_bar": bar,
        "enable_model_summary": False,  # the ModelSummary callback above, when progress
        "num_sanity_val_steps": 0,
        "gradient_clip_val": cfg.grad_clip if cfg.grad_clip > 0 else None,
        "default_root_dir": out,
    }

    if world > 1 and len(val_ds) < world:
        raise InputError(f"{len(val_ds)} validation windows cannot feed {world} processes")
    if cfg.strategy == "ddp_spawn":
        # Spawned processes receive the module's tensors through shared memory; the default
        # file-descriptor passing fails in some containers ("unable to resize file").
        torch.multiprocessing.set_sharing_strategy("file_system")
    with _quiet_lightning(not progress):
        trainer = pl.Trainer(**trainer_kwargs(cfg, model_name), **common)
        trainer.fit(module, train_dl, val_dl, ckpt_path=ckpt_path)

    # From curves.csv, not the module: under ddp_spawn this process's module never trained.
    hist = read_curves(curves_path) if curves_path.is_file() else []
    if not hist:
        raise InputError("training ran no epoch", file=out)
    vals = [r["val_l1"] for r in hist]
    best_epoch = int(min(range(len(vals)), key=lambda i: (math.isnan(vals[i]), vals[i])))
    return FitResult(
        best_checkpoint=best_path,
        last_checkpoint=last_path,
        curves_csv=curves_path,
        best_val_mae=float(vals[best_epoch]),
        best_epoch=int(hist[best_epoch]["epoch"]),
        epochs_run=len(hist),
        seconds=time.perf_counter() - t0,
    )
