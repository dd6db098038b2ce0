"""What fit() writes and shows while it trains: curves.csv, a progress bar on stderr, and
Lightning's info lines silenced when asked."""

from __future__ import annotations

import csv
import io
import logging
import sys
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, redirect_stdout
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
from lightning.pytorch.callbacks import Callback, TQDMProgressBar

from brakedist.io import write_text_atomic
from brakedist.train.module import BrakeRegressor

CURVE_FIELDS = ("epoch", "train_l1", "val_l1", "lr")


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


class CurvesCallback(Callback):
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


class StderrProgressBar(TQDMProgressBar):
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


def stderr_is_terminal() -> bool:
    """Whether stderr is a terminal (where a progress bar is worth drawing)."""
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # replaced or closed stream
        return False


def read_curves(path: Path) -> list[dict[str, float]]:
    """The rows of a curves.csv as dicts of floats (``epoch`` as int).

    Args:
        path: curves.csv written by ``fit``.
    """
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [{k: int(v) if k == "epoch" else float(v) for k, v in r.items()} for r in rows]


@contextmanager
def quiet_lightning(quiet: bool) -> Iterator[None]:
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
            # With --logger: the metrics are logged per epoch, so no step interval applies.
            warnings.filterwarnings("ignore", ".*smaller than the logging interval.*")
            yield
    finally:
        for n, lvl in zip(names, old, strict=True):
            logging.getLogger(n).setLevel(lvl)
