"""Training configuration: one frozen dataclass, saved whole in every checkpoint."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from brakedist.errors import InputError

_OPTIMIZERS = ("sgd", "adamw")
_SCHEDULERS = ("none", "cosine")
PRECISIONS = ("auto", "32", "bf16")
STRATEGIES = ("auto", "ddp", "ddp_spawn")


@dataclass(frozen=True)
class TrainConfig:
    """How to train one model.

    Attributes:
        preset: name of the preset this config came from.
        optimizer: ``"sgd"`` or ``"adamw"``.
        lr: learning rate.
        momentum: SGD momentum (ignored by AdamW).
        weight_decay: weight decay (decoupled for AdamW).
        epochs: maximum number of epochs.
        batch_size: training batch size.
        seed: seed of every random draw (initialisation, shuffling, dropout).
        patience: early stopping on validation MAE after this many epochs without
            improvement; 0 turns it off.
        scheduler: ``"none"`` or ``"cosine"`` (cosine annealing over ``epochs``, per epoch).
        grad_clip: gradient-norm clip; 0 turns it off.
        num_workers: DataLoader workers (0: load in the main process).
        precision: ``"32"`` (fp32), ``"bf16"`` (Lightning's ``bf16-mixed``: bf16 autocast,
            fp32 weights) or ``"auto"``: per model and device, as measured
            (:func:`brakedist.train.hardware.resolve_precision`).
        devices: processes (one per GPU, or CPU processes) training data-parallel; the
            batch size is the global batch (each process takes ``batch_size / devices``), so
            the optimisation does not depend on the number of devices.
        nodes: machines, ``devices`` processes each (Lightning's ``num_nodes``; launched by
            torchrun or SLURM).
        strategy: ``"auto"`` (Lightning's: ``ddp`` for several devices), ``"ddp"`` (one
            process per device, launched by Lightning, torchrun or SLURM) or ``"ddp_spawn"``
            (processes spawned from this one: notebooks, tests).
    """

    preset: str = "default"
    optimizer: str = "adamw"
    lr: float = 1e-3
    momentum: float = 0.9
    weight_decay: float = 1e-4
    epochs: int = 30
    batch_size: int = 64
    seed: int = 0
    patience: int = 8
    scheduler: str = "cosine"
    grad_clip: float = 1.0
    num_workers: int = 0
    precision: str = "auto"
    devices: int = 1
    nodes: int = 1
    strategy: str = "auto"

    def __post_init__(self) -> None:
        if self.optimizer not in _OPTIMIZERS:
            raise InputError(f"optimizer must be one of {_OPTIMIZERS}, got {self.optimizer!r}")
        if self.scheduler not in _SCHEDULERS:
            raise InputError(f"scheduler must be one of {_SCHEDULERS}, got {self.scheduler!r}")
        if not self.lr > 0:
            raise InputError(f"lr must be positive, got {self.lr}")
        if self.epochs < 1 or self.batch_size < 1:
            raise InputError("epochs and batch_size must be at least 1")
        if self.precision not in PRECISIONS:
            raise InputError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.strategy not in STRATEGIES:
            raise InputError(f"strategy must be one of {STRATEGIES}, got {self.strategy!r}")
        if self.devices < 1 or self.nodes < 1:
            raise InputError(f"devices and nodes must be >= 1, got {self.devices}, {self.nodes}")
        if self.batch_size % (self.devices * self.nodes):
            raise InputError(
                f"batch_size {self.batch_size} must be a multiple of devices x nodes "
                f"{self.devices * self.nodes} (it is the global batch, split evenly)"
            )
        if self.patience < 0 or self.grad_clip < 0 or self.num_workers < 0:
            raise InputError("patience, grad_clip and num_workers must be >= 0")

    @classmethod
    def from_preset(cls, name: str, **overrides: Any) -> TrainConfig:
        """A preset, with some fields replaced.

        Args:
            name: one of ``presets()``.
            **overrides: fields to replace (unknown names are an InputError).

        Returns:
            The config.
        """
        table = presets()
        if name not in table:
            raise InputError(f"unknown training preset {name!r}; known: {', '.join(table)}")
        _check_names(overrides)
        return replace(table[name], **overrides)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of all fields (JSON-safe)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """Inverse of ``to_dict``.

        Args:
            d: a dict of fields; missing fields take the dataclass defaults.

        Returns:
            The config.
        """
        _check_names(d)
        return cls(**d)


def _check_names(d: dict[str, Any]) -> None:
    known = {f.name for f in fields(TrainConfig)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise InputError(f"unknown training setting(s) {unknown}; known: {sorted(known)}")


def presets() -> dict[str, TrainConfig]:
    """The named presets.

    - ``paper``: the paper's optimiser, SGD lr 5e-6 momentum 0.9, 100 epochs, no scheduler,
      no weight decay, no early stopping (best model on validation). The paper gives no
      batch size; 32 is our choice.
    - ``default``: faster and better suited to few sessions: AdamW lr 1e-3 weight decay 1e-4,
      cosine schedule, 30 epochs, batch 64, early stopping after 8 epochs, grad clip 1.
    - ``quick``: for tests and smoke runs: the default optimiser, 2 epochs, batch 16.

    Returns:
        Preset name -> config.
    """
    return {
        "paper": TrainConfig(
            preset="paper",
            optimizer="sgd",
            lr=5e-6,
            momentum=0.9,
            weight_decay=0.0,
            epochs=100,
            batch_size=32,
            patience=0,
            scheduler="none",
            grad_clip=0.0,
        ),
        "default": TrainConfig(preset="default"),
        "quick": TrainConfig(
            preset="quick", epochs=2, batch_size=16, patience=0, scheduler="none", lr=3e-3
        ),
    }
