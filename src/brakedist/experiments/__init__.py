"""Experiments: one training run, the length sweep, and the full reproduction."""

from brakedist.experiments.runs import (
    RunSpec,
    evaluate_run,
    load_run,
    reference_predictions,
    train_run,
)

__all__ = ["RunSpec", "evaluate_run", "load_run", "reference_predictions", "train_run"]
