"""Training: config presets, the LightningModule, fit(), checkpoints and prediction."""

from brakedist.train.checkpoint import AtomicCheckpointIO, load_checkpoint, predict
from brakedist.train.config import TrainConfig, presets
from brakedist.train.fit import FitResult, ModelSpec, fit
from brakedist.train.module import BrakeRegressor

__all__ = [
    "AtomicCheckpointIO",
    "BrakeRegressor",
    "FitResult",
    "ModelSpec",
    "TrainConfig",
    "fit",
    "load_checkpoint",
    "predict",
    "presets",
]
