"""One training run: split, normalise on training sessions, fit, score the test sessions.

A run folder holds ``run.json`` (the resolved spec: enough to rebuild the split),
``best.ckpt``/``last.ckpt`` and ``curves.csv`` from training, and ``metrics.json`` and
``predictions.csv`` from evaluation.

A run owns its folder (:func:`~brakedist.ownership.own_folder`: a lock, and a
failed run removes what it wrote), and the data set in ``run.json`` is an absolute,
resolved path, so the run means the same from any folder. Scores and the reference rows
come from :mod:`~brakedist.experiments.scoring`.
"""

from __future__ import annotations

import json
from contextlib import nullcontext
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from brakedist.data.dataset import Dataset, load_dataset
from brakedist.data.windows import Normalizer, WindowTable, build_windows, gather, labels_for
from brakedist.errors import InputError, excerpt
from brakedist.experiments.scoring import run_metrics, run_references, score, write_predictions
from brakedist.experiments.speed import speed_rmse_mph
from brakedist.experiments.tracker_run import (
    check_tracker_spec,
    load_tracker_scorer,
    train_tracker,
)
from brakedist.io import write_json
from brakedist.ownership import own_folder, reading_folder
from brakedist.ranks import current_launch, is_main_process
from brakedist.runfolder import RunFolder, RunSpec, load_run, same_run, split_for, subsample

__all__ = ["evaluate_run", "train_run"]


def train_run(
    spec: RunSpec,
    out: str | Path,
    *,
    ds: Dataset | None = None,
    resume: bool = False,
    reuse: bool = False,
    progress: bool = True,
    logger: str | None = None,
) -> dict:
    """Train one model on one fold and score its test windows.

    Args:
        spec: what to train.
        out: run folder.
        ds: the loaded data set (loaded from ``spec.dataset`` when None).
        resume: continue an interrupted run from out/last.ckpt.
        reuse: where ``out`` already holds this run (:func:`same_run`: the same spec,
            length, training settings and data digest), return its metrics.json without
            training; where it holds this run interrupted (a last.ckpt but no metrics),
            continue it from last.ckpt. Anything else is trained anew. ``reproduce
            --resume`` uses it.
        progress: progress bars.
        logger: a Lightning logger for the training (``csv``, ``tensorboard``,
            ``mlflow``; :mod:`brakedist.train.loggers`), or None.

    Under a distributed launch (torchrun, SLURM, Lightning's ``ddp`` launcher) every rank
    calls this alike: rank 0 owns the folder (its lock, run.json, the scores), the other
    ranks train their share, write nothing and return an empty dict (``reuse`` is for one
    process: ``reproduce`` runs there).

    Returns:
        The test metrics (also written to out/metrics.json); {} on a rank other than 0.

    Raises:
        InputError: a bad spec or data set; a logger that is unknown or not installed; an
            output folder that cannot be written or that another process holds. On any
            failure the folder is left as it was found (created folders removed); with
            ``resume`` it is kept, checkpoints and all.
    """
    # The registry is light; Lightning loads below, for a network only.
    from brakedist.models.registry import check_length, model_kind

    length = spec.resolved_length()
    tracker = model_kind(spec.model) == "tracker"
    if tracker:  # its length is checked at the data set's rate, once that is read
        check_tracker_spec(spec, logger)
        if current_launch().external:  # every rank would fit it: none may follow rank 0
            raise InputError(
                f"{spec.model} trains in one process: start it once, not under a launcher"
            )
    else:
        check_length(spec.model, length, **spec.model_kwargs)  # exit 2 before any loading
        from brakedist.train.loggers import check_logger  # Lightning: a network's only

        check_logger(logger)  # a missing package too: exit 2 before the folder is made
    # The data set as an absolute, resolved path: run.json must mean the same from any
    # working directory (a relative "./d" would name another data set elsewhere).
    spec = replace(spec, dataset=str(Path(spec.dataset).resolve()))
    if not is_main_process():  # no lock, no progress: rank 0 holds and shows them
        return _train_run(spec, Path(out), length, ds, resume, False, False, logger, main=False)
    with own_folder(out, keep_on_failure=resume or reuse) as folder:
        if tracker:
            return train_tracker(spec, folder, length, ds, reuse, progress)
        return _train_run(spec, folder, length, ds, resume, reuse, progress, logger)


def _run_meta(spec: RunSpec, length: int, cfg: Any, ds: Dataset) -> dict:
    """What run.json holds: the spec, length, settings and the data set's digest."""
    return {
        "spec": asdict(spec),
        "length": length,
        "train_config": cfg.to_dict(),
        "data_digest": ds.digest(),
    }


def _train_run(
    spec: RunSpec,
    out: Path,
    length: int,
    ds: Dataset | None,
    resume: bool,
    reuse: bool,
    progress: bool,
    logger: str | None,
    main: bool = True,
) -> dict:
    """train_run's body, inside the run folder's lock (``main``; the other ranks train
    only)."""
    # Lightning loads only when a model trains (runs also serves the reference rows).
    from brakedist.train.checkpoint import load_checkpoint, predict
    from brakedist.train.config import TrainConfig
    from brakedist.train.fit import ModelSpec, fit

    ds = ds or load_dataset(spec.dataset, progress=progress, min_window=length)
    split = split_for(ds, spec)
    if len(split.train) == 0 or len(split.val) == 0 or len(split.test) == 0:
        raise InputError(
            f"the {spec.protocol} split at length {length} leaves a part without windows; "
            "use more sessions or a shorter window"
        )
    train_table = subsample(split.train, spec.max_train_windows, spec.seed)
    norm = Normalizer.fit(ds, split.sessions("train").tolist())
    # The spec's seed fixes the split and, unless overrides name another, the training.
    cfg = TrainConfig.from_preset(spec.preset, **{"seed": spec.seed, **spec.overrides})
    if main:
        meta = _run_meta(spec, length, cfg, ds)
        state = same_run(out, meta) if reuse else None
        if state == "done":
            try:
                return {**json.loads(RunFolder(out).metrics_json.read_text()), "reused": True}
            except (OSError, ValueError):
                state = None  # unreadable metrics: train it again
        resume = resume or state == "interrupted"
        write_json(RunFolder(out).run_json, meta)
    model = ModelSpec(
        spec.model,
        length=length,
        sample_rate=ds.sample_rate,
        norm_mean=norm.mean,
        norm_std=norm.std,
        model_kwargs=spec.model_kwargs,
    )
    result = fit(
        model,
        (gather(ds, train_table), labels_for(ds, train_table)),
        (gather(ds, split.val), labels_for(ds, split.val)),
        cfg,
        out,
        resume=resume,
        progress=progress,
        logger=logger,
    )
    if not main:
        return {}
    module, ckpt_meta = load_checkpoint(result.best_checkpoint)
    pred = predict(module, gather(ds, split.test))
    m = run_metrics(
        ds,
        split.test,
        pred,
        spec,
        length,
        best_val_mae_ft=result.best_val_mae,
        best_epoch=result.best_epoch,
        epochs_run=result.epochs_run,
        train_seconds=result.seconds,
        n_train_windows=len(train_table),
        precision=ckpt_meta.get("train_config", {}).get("precision"),  # as trained, not "auto"
    )
    # metrics.json last: its presence marks a finished run (same_run).
    write_predictions(RunFolder(out).predictions_csv, ds, split.test, pred)
    write_json(RunFolder(out).metrics_json, m)
    return m


def evaluate_run(
    run: str | Path,
    data: str | Path | None = None,
    out: str | Path | None = None,
    progress: bool = True,
) -> dict:
    """Score a trained run: its own test sessions, or every session of another data set.

    Args:
        run: run folder.
        data: another data set; None scores the run's own test split.
        out: folder for metrics.json and predictions.csv (default: the run folder).
        progress: progress bars while loading.

    Returns:
        The metrics (also written to the output folder's metrics.json).

    Raises:
        InputError: not a run folder; a checkpoint that is not ours (or holds code); a
            run.json naming its data set by a relative path (written before paths were
            resolved: pass ``data``); an output folder that cannot be written or that
            another process holds; data that break the contract or the model's rate.
    """
    spec, model = load_run(run)
    if data is None and not Path(spec.dataset).is_absolute():
        # Written before run.json held resolved paths: relative to an unknown folder.
        raise InputError(
            f"run.json names its data set by the relative path {excerpt(spec.dataset)}, "
            "which may mean another data set from here; pass --data",
            file=Path(run),
        )
    folder = RunFolder.of(run).path
    dest = RunFolder(folder).scores_folder(data, out)
    # Written elsewhere, the run is read under its lock shared: never mid-training.
    reading = nullcontext() if dest.resolve() == folder.resolve() else reading_folder(folder)
    # The output folder first: a bad --out fails before the model and the data load.
    with reading, own_folder(dest) as dest:
        scorer = load_tracker_scorer(model) if model.suffix == ".npz" else _NetworkScorer(model)
        return _evaluate(spec, scorer, data, dest, progress)


class _NetworkScorer:
    """A network's checkpoint, predicting on a data set's windows as a run scores them."""

    def __init__(self, ckpt: Path):
        from brakedist.train.checkpoint import load_checkpoint  # Lightning: only now

        self.module, meta = load_checkpoint(ckpt)
        self.sample_rate = meta.get("contract", {}).get("sample_rate")

    def predict(self, ds: Dataset, table: WindowTable) -> tuple[np.ndarray, None]:
        from brakedist.train.checkpoint import predict  # Lightning: only now

        return predict(self.module, gather(ds, table)), None


def _evaluate(spec: RunSpec, scorer, data, dest: Path, progress: bool) -> dict:
    """evaluate_run's body, inside the output folder's lock."""
    # The registry (torch) as train_run loads it: a run.json naming an unknown model is one
    # line even where its length is written out (a tracker's run records it).
    from brakedist.models.registry import model_kind

    model_kind(spec.model)
    length = spec.resolved_length()
    ds = load_dataset(data or spec.dataset, progress=progress, min_window=length)
    fs = float(scorer.sample_rate or ds.sample_rate)
    if abs(ds.sample_rate - fs) > 1e-6 * fs:
        raise InputError(
            f"data sampled at {ds.sample_rate:g} Hz; the model was trained at {fs:g} Hz",
            file=data or spec.dataset,
        )
    if data is None:
        table = split_for(ds, spec).test
    else:
        table = build_windows(ds, range(ds.n_sessions), length)
    if len(table) == 0:
        raise InputError(
            f"no session is long enough for a window of {length} samples", file=data or spec.dataset
        )
    pred, speed = scorer.predict(ds, table)
    m = score(ds, table, pred)
    m.update(
        model=spec.model,
        protocol=spec.protocol if data is None else "external",
        fold=spec.fold,
        length=length,
        data=str(Path(data).resolve()) if data else spec.dataset,
    )
    if speed is not None:
        m["speed_rmse_mph"] = speed_rmse_mph(ds, table, speed)
    refs = run_references(spec, ds, table, data, progress)
    if refs:
        m["references"] = {name: score(ds, table, p) for name, p in refs.items()}
    write_json(RunFolder(dest).metrics_json, m)
    write_predictions(RunFolder(dest).predictions_csv, ds, table, pred, speed)
    return m
