"""Experiment loggers for fit() (``brakedist train --logger``): Lightning's own, in the run.

- ``csv``: :class:`~lightning.pytorch.loggers.CSVLogger`, ``RUN/logs/version_N/metrics.csv``
  and ``hparams.yaml``;
- ``tensorboard``: :class:`~lightning.pytorch.loggers.TensorBoardLogger`,
  ``RUN/tensorboard/version_N`` (needs ``tensorboard``, or ``tensorboardX``);
- ``mlflow``: :class:`~lightning.pytorch.loggers.MLFlowLogger` on a file store,
  ``file:RUN/mlruns``, experiment ``brakedist``, the run named after its folder (needs
  ``mlflow``); ``MLFLOW_TRACKING_URI``, where set, names another store (a server, a
  database) instead. MLflow 3 keeps the file store in maintenance mode and refuses it
  unless ``MLFLOW_ALLOW_FILE_STORE=true``: that is set for this process when the file
  store is used (a value the user set is kept).

Each run logs ``train_l1`` and ``val_l1`` (ft) per epoch, the learning rate, and the
module's hyperparameters. ``version_N`` counts up: a ``--resume`` logs into a new version.
Without a logger (the default) fit() writes only its own ``curves.csv``.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path

from lightning.pytorch.loggers import CSVLogger, Logger, MLFlowLogger, TensorBoardLogger

from brakedist.errors import InputError

#: The loggers ``--logger`` takes.
LOGGERS = ("csv", "tensorboard", "mlflow")
# The optional packages each needs (any one of them), the first named in the error.
_NEEDS = {"tensorboard": ("tensorboard", "tensorboardX"), "mlflow": ("mlflow",)}


def _importable(name: str) -> bool:
    try:
        importlib.import_module(name)
    except ImportError:
        return False
    return True


def check_logger(kind: str | None) -> None:
    """Refuse an unknown logger, or one whose package is not installed, before any work.

    Args:
        kind: ``csv``, ``tensorboard``, ``mlflow``, or None (no logger).

    Raises:
        InputError: an unknown name, or a missing package (the line says what to install).
    """
    if kind is None:
        return
    if kind not in LOGGERS:
        raise InputError(f"--logger must be one of {', '.join(LOGGERS)}, got {kind!r}")
    needs = _NEEDS.get(kind, ())
    if needs and not any(_importable(n) for n in needs):
        raise InputError(
            f"--logger {kind} needs the {needs[0]} package, which is not installed: "
            f"pip install {needs[0]}"
        )


def make_logger(kind: str | None, run_dir: Path) -> Logger | bool:
    """The Lightning logger ``kind`` names, writing under ``run_dir``.

    Args:
        kind: ``csv``, ``tensorboard``, ``mlflow``, or None.
        run_dir: the run folder.

    Returns:
        The logger, or False (Lightning's "no logger") for None.

    Raises:
        InputError: see :func:`check_logger`.
    """
    check_logger(kind)
    run_dir = Path(run_dir).resolve()
    if kind is None:
        return False
    if kind == "csv":
        return CSVLogger(save_dir=run_dir, name="logs")
    if kind == "tensorboard":
        return TensorBoardLogger(save_dir=run_dir, name="tensorboard", default_hp_metric=False)
    uri = os.environ.get("MLFLOW_TRACKING_URI") or f"file:{run_dir / 'mlruns'}"
    if uri.startswith("file:"):
        os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
    return MLFlowLogger(experiment_name="brakedist", run_name=run_dir.name, tracking_uri=uri)
