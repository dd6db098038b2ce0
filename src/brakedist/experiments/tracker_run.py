"""A tracker's run (``brakedist train DS --model ordertrack``): the same folder as a network's.

``run.json`` (the spec, the window length, the tracker's settings, the data digest), the
model file ``model.npz`` in place of the checkpoints, ``metrics.json`` (the test sessions'
metrics, the reference rows on the same windows, the speed read-out's error where truth.csv
exists, the model's size and cost) and ``predictions.csv`` (with the speed read off each
window). The tracker chooses nothing on validation windows, so it fits on the training and
validation sessions of the split (never the test sessions), as the reproduction fits it.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from brakedist.data.dataset import Dataset, load_dataset
from brakedist.data.layout import PAPER_SAMPLE_RATE
from brakedist.data.windows import WindowTable, gather, union_tables
from brakedist.errors import InputError
from brakedist.experiments.scoring import (
    reference_predictions,
    run_metrics,
    score,
    write_predictions,
)
from brakedist.experiments.speed import speed_rmse_mph
from brakedist.io import write_json
from brakedist.models.contract import fit_windows
from brakedist.models.ordertrack import OrderTracker
from brakedist.models.registry import check_length, create_model
from brakedist.runfolder import RunFolder, RunSpec, same_run, split_for

#: TrainConfig overrides that mean nothing to a tracker (it has no epochs, optimiser or
#: processes): a run that names one is refused rather than silently ignoring it.
NETWORK_ONLY = ("epochs", "batch_size", "precision", "devices", "nodes", "strategy", "lr")


def check_tracker_spec(spec: RunSpec, logger: str | None) -> None:
    """Refuse, in one line, a tracker run that names a network's training option.

    Args:
        spec: the run spec.
        logger: the run's Lightning logger, if any.
    """
    named = sorted(set(spec.overrides) & set(NETWORK_ONLY))
    if named or logger or spec.preset != "default" or spec.max_train_windows is not None:
        what = named or (["--logger"] if logger else []) or ["--preset/--max-train-windows"]
        raise InputError(
            f"{spec.model} is a tracker: it fits in one pass, in one process; "
            f"{', '.join(what)} apply to networks only"
        )


class TrackerScorer:
    """A fitted tracker, predicting on a data set's windows as a run scores them.

    Args:
        tracker: the fitted tracker (its ``name`` says whether it fuses a measured speed).
    """

    def __init__(self, tracker: OrderTracker):
        self.tracker = tracker
        self.sample_rate = float(tracker.sample_rate)

    def predict(self, ds: Dataset, table: WindowTable) -> tuple[np.ndarray, np.ndarray]:
        """Distances (ft) and the speed read off each window (m/s).

        Raises:
            InputError: ``ordertrack+speed`` on sessions without a measured speed.
        """
        det = self.tracker.predict_details(gather(ds, table, self.tracker.context_samples))
        if self.tracker.name != "ordertrack+speed":
            return det["distance_ft"], det["speed_mps"]
        vm = ds.measured_speeds_mph[table.session]
        if not np.isfinite(vm).all():
            raise InputError(
                "ordertrack+speed predicts with each session's measured speed: "
                "data_entry.csv lacks measured_speed_mph for some sessions"
            )
        return self.tracker.fused_distance(det, vm), det["speed_mps"]


def load_tracker_scorer(path: Path) -> TrackerScorer:
    """The scorer of a tracker's ``model.npz``.

    Args:
        path: the model file.
    """
    return TrackerScorer(OrderTracker.load(path))


def model_figures(tracker: OrderTracker, length: int) -> dict[str, Any]:
    """The fitted tracker's size and cost: what ``brakedist models`` cannot know before a fit.

    Args:
        tracker: the fitted tracker.
        length: the window length, samples.
    """
    return {
        "n_fitted_values": int(
            sum(
                np.asarray(a).size
                for t in (tracker, tracker.context)
                if t is not None
                for a in t.state.to_arrays().values()
            )
        ),
        "macs_per_window": tracker.macs_per_window(length),
        "torch_free": True,
    }


def _check_surfaces(ds: Dataset, train: WindowTable, spec: RunSpec) -> None:
    """One line naming the surface, where the fold leaves a tracker too few sessions of it."""
    have = {s: 0 for s in sorted(set(ds.surfaces.tolist()))}
    for s in np.unique(train.session).tolist():
        have[ds.entries[s].surface] += 1
    for surface, n in have.items():
        if n < 2:
            raise InputError(
                f"the {spec.protocol} split's fold {spec.fold} leaves {n} training session(s) "
                f"on {surface}; a tracker needs at least 2 a surface: record more {surface} "
                "sessions (or drop the surface)"
            )


def tracker_length(spec: RunSpec, length: int, ds: Dataset) -> int:
    """The run's window length at the data set's rate, checked against it and every span.

    A length the run names is samples, as given; none named: the model's default duration
    (``length`` samples at the paper's 25 kHz, 0.25 s) at the data set's rate.

    Raises:
        InputError: a length the tracker cannot read at this rate, or a session whose valid
            span is shorter than one window.
    """
    if spec.length is None:
        length = max(1, int(round(length * ds.sample_rate / PAPER_SAMPLE_RATE)))
    check_length(spec.model, length, ds.sample_rate)
    for e in ds.entries:
        if e.valid_stop - e.valid_start < length:
            raise InputError(
                f"valid span of {e.valid_stop - e.valid_start} samples is shorter than one "
                f"window ({length} samples at {ds.sample_rate:g} Hz)",
                file=e.file,
            )
    return length


def train_tracker(
    spec: RunSpec, out: Path, length: int, ds: Dataset | None, reuse: bool, progress: bool
) -> dict:
    """Fit a tracker on one fold's training sessions and score its test sessions.

    Args:
        spec: the run (a tracker's name in ``spec.model``).
        out: the run folder (its lock held by the caller).
        length: the window length, samples.
        ds: the loaded data set, or None to load ``spec.dataset``.
        reuse: return a finished run's metrics.json when run.json is the same.
        progress: progress bars while loading.

    Returns:
        The test metrics (also written to metrics.json).
    """
    ds = ds or load_dataset(spec.dataset, progress=progress)
    length = tracker_length(spec, length, ds)
    spec = replace(spec, length=length)  # the split's windows: at the data set's rate
    split = split_for(ds, spec)
    if len(split.train) == 0 or len(split.test) == 0:
        raise InputError(
            f"the {spec.protocol} split at length {length} leaves a part without windows; "
            "use more sessions or a shorter window"
        )
    # the model's settings (its defaults), recorded in run.json
    config = create_model(spec.model, length, ds.sample_rate).config
    meta = {
        "spec": asdict(spec),
        "length": length,
        "train_config": {"kind": "tracker", **asdict(config)},
        "data_digest": ds.digest(),
    }
    folder = RunFolder(out)
    if reuse and same_run(out, meta) == "done":
        try:
            return {**json.loads(folder.metrics_json.read_text()), "reused": True}
        except (OSError, ValueError):
            pass  # unreadable metrics: fit it again
    train = union_tables(split.train, split.val)
    _check_surfaces(ds, train, spec)
    write_json(folder.run_json, meta)
    t0 = time.perf_counter()
    tracker = fit_windows(spec.model, ds, train, config=config)
    seconds = time.perf_counter() - t0
    tracker.save(folder.ordertrack_npz)
    pred, speed = TrackerScorer(tracker).predict(ds, split.test)
    m = run_metrics(
        ds,
        split.test,
        pred,
        spec,
        length,
        train_seconds=seconds,
        n_train_windows=len(train),
        speed_rmse_mph=speed_rmse_mph(ds, split.test, speed),
        **model_figures(tracker, length),
    )
    m["references"] = {
        name: score(ds, split.test, p) for name, p in reference_predictions(ds, split).items()
    }
    write_predictions(folder.predictions_csv, ds, split.test, pred, speed)
    write_json(folder.metrics_json, m)  # last: its presence marks a finished run
    return m
