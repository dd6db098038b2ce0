"""One training run: split, normalise on training sessions, fit, score the test sessions.

A run folder holds ``run.json`` (the resolved spec: enough to rebuild the split),
``best.ckpt``/``last.ckpt`` and ``curves.csv`` from training, and ``metrics.json`` and
``predictions.csv`` from evaluation.

A run owns its folder (:func:`~brakedist.experiments.ownership.own_folder`: a lock, and a
failed run removes what it wrote), and the data set in ``run.json`` is an absolute,
resolved path, so the run means the same from any folder. Scores and the reference rows
come from :mod:`~brakedist.experiments.scoring`.
"""

from __future__ import annotations

import json
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from brakedist.data.dataset import Dataset, load_dataset
from brakedist.data.splits import Split, make_split
from brakedist.data.windows import Normalizer, WindowTable, build_windows, gather, labels_for
from brakedist.errors import InputError, excerpt
from brakedist.experiments.ownership import LOCK_NAME, own_folder, reading_folder
from brakedist.experiments.scoring import (
    reference_predictions,
    references_on,
    references_with_mean,
    score,
    write_predictions,
)
from brakedist.io import write_json, write_text_atomic
from brakedist.runfolder import RunFolder

# Names other modules import from here: the folder lock and the scoring now live in
# experiments.ownership and experiments.scoring (and write_text_atomic in brakedist.io).
__all__ = [
    "LOCK_NAME",
    "RunSpec",
    "evaluate_run",
    "load_run",
    "own_folder",
    "reference_predictions",
    "references_on",
    "score",
    "split_for",
    "train_run",
    "write_predictions",
    "write_text_atomic",
]


@dataclass(frozen=True)
class RunSpec:
    """Everything that defines one training run (saved as run.json).

    Args:
        dataset: data set path.
        model: registry name.
        protocol: ``paper`` (window shuffle; leaks) or ``session`` (grouped K-fold).
        fold: fold index, from 0.
        length: window length in samples (None: the model's default).
        preset: training preset (``paper``, ``default``, ``quick``).
        seed: seed of the split and the training.
        k: number of folds of the session protocol.
        max_train_windows: train on a seeded random subset of at most this many windows
            (the default profile uses it to keep the big CNNs within a CPU budget).
        overrides: TrainConfig fields overriding the preset (e.g. epochs).
        model_kwargs: extra model-factory arguments.
    """

    dataset: str
    model: str
    protocol: str = "session"
    fold: int = 0
    length: int | None = None
    preset: str = "default"
    seed: int = 0
    k: int = 5
    max_train_windows: int | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    model_kwargs: dict[str, Any] = field(default_factory=dict)

    def resolved_length(self) -> int:
        """The window length, from the spec or the model's default."""
        from brakedist.models.registry import default_length  # torch: only when asked

        return int(default_length(self.model) if self.length is None else self.length)


def _subsample(table: WindowTable, n: int | None, seed: int) -> WindowTable:
    if n is None or len(table) <= n:
        return table
    rng = np.random.default_rng([seed, 7])
    return table.subset(np.sort(rng.choice(len(table), size=n, replace=False)))


def split_for(ds: Dataset, spec: RunSpec) -> Split:
    """The split a spec names (deterministic: evaluation rebuilds it from run.json).

    Args:
        ds: the data set.
        spec: the run spec.
    """
    return make_split(
        ds, spec.protocol, spec.resolved_length(), fold=spec.fold, k=spec.k, seed=spec.seed
    )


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

    Returns:
        The test metrics (also written to out/metrics.json).

    Raises:
        InputError: a bad spec or data set; a logger that is unknown or not installed; an
            output folder that cannot be written or that another process holds. On any
            failure the folder is left as it was found (created folders removed); with
            ``resume`` it is kept, checkpoints and all.
    """
    # torch and Lightning load after the spec checks.
    from brakedist.models.registry import check_length
    from brakedist.train.loggers import check_logger

    length = spec.resolved_length()
    check_length(spec.model, length, **spec.model_kwargs)  # exit 2 before any loading
    check_logger(logger)  # a missing package too: exit 2 before the folder is made
    # The data set as an absolute, resolved path: run.json must mean the same from any
    # working directory (a relative "./d" would name another data set elsewhere).
    spec = replace(spec, dataset=str(Path(spec.dataset).resolve()))
    with own_folder(out, keep_on_failure=resume or reuse) as folder:
        return _train_run(spec, folder, length, ds, resume, reuse, progress, logger)


def _run_meta(spec: RunSpec, length: int, cfg: Any, ds: Dataset) -> dict:
    """What run.json holds: the spec, length, settings and the data set's digest."""
    return {
        "spec": asdict(spec),
        "length": length,
        "train_config": cfg.to_dict(),
        "data_digest": ds.digest(),
    }


def same_run(out: str | Path, meta: dict) -> str | None:
    """Whether ``out`` already holds the run ``meta`` describes, and how far it got.

    Args:
        out: a run folder.
        meta: the run.json the run would write (:func:`_run_meta`).

    Returns:
        ``"done"`` (run.json equal to ``meta``, with best.ckpt, metrics.json and
        predictions.csv), ``"interrupted"`` (equal run.json and a last.ckpt, no metrics),
        or None (anything else: absent, another spec, settings or data, unreadable).
    """
    f = RunFolder(out)
    try:
        if json.loads(f.run_json.read_text()) != json.loads(json.dumps(meta)):
            return None
    except (OSError, ValueError):
        return None
    if f.best_ckpt.is_file() and f.metrics_json.is_file() and f.predictions_csv.is_file():
        return "done"
    return "interrupted" if f.last_ckpt.is_file() else None


def _train_run(
    spec: RunSpec,
    out: Path,
    length: int,
    ds: Dataset | None,
    resume: bool,
    reuse: bool,
    progress: bool,
    logger: str | None,
) -> dict:
    """train_run's body, inside the run folder's lock."""
    # Lightning loads only when a model trains (runs also serves the reference rows).
    from brakedist.train.checkpoint import load_checkpoint, predict
    from brakedist.train.config import TrainConfig
    from brakedist.train.fit import fit

    ds = ds or load_dataset(spec.dataset, progress=progress, min_window=length)
    split = split_for(ds, spec)
    if len(split.train) == 0 or len(split.val) == 0 or len(split.test) == 0:
        raise InputError(
            f"the {spec.protocol} split at length {length} leaves a part without windows; "
            "use more sessions or a shorter window"
        )
    train_table = _subsample(split.train, spec.max_train_windows, spec.seed)
    norm = Normalizer.fit(ds, split.sessions("train").tolist())
    # The spec's seed fixes the split and, unless overrides name another, the training.
    cfg = TrainConfig.from_preset(spec.preset, **{"seed": spec.seed, **spec.overrides})
    meta = _run_meta(spec, length, cfg, ds)
    state = same_run(out, meta) if reuse else None
    if state == "done":
        try:
            return {**json.loads(RunFolder(out).metrics_json.read_text()), "reused": True}
        except (OSError, ValueError):
            state = None  # unreadable metrics: train it again
    resume = resume or state == "interrupted"
    write_json(RunFolder(out).run_json, meta)
    result = fit(
        spec.model,
        (gather(ds, train_table), labels_for(ds, train_table)),
        (gather(ds, split.val), labels_for(ds, split.val)),
        cfg,
        out,
        length=length,
        sample_rate=ds.sample_rate,
        norm_mean=norm.mean,
        norm_std=norm.std,
        model_kwargs=spec.model_kwargs,
        resume=resume,
        progress=progress,
        logger=logger,
    )
    module, _ = load_checkpoint(result.best_checkpoint)
    pred = predict(module, gather(ds, split.test))
    m = score(ds, split.test, pred)
    m.update(
        model=spec.model,
        protocol=spec.protocol,
        fold=spec.fold,
        length=length,
        best_val_mae_ft=result.best_val_mae,
        best_epoch=result.best_epoch,
        epochs_run=result.epochs_run,
        train_seconds=result.seconds,
        n_train_windows=len(train_table),
        data=str(spec.dataset),
    )
    # metrics.json last: its presence marks a finished run (same_run).
    write_predictions(RunFolder(out).predictions_csv, ds, split.test, pred)
    write_json(RunFolder(out).metrics_json, m)
    return m


def load_run(run: str | Path) -> tuple[RunSpec, Path]:
    """The spec and best checkpoint of a run folder (or a checkpoint file's folder).

    Args:
        run: run folder, or a checkpoint inside one.
    """
    run = Path(run)
    folder = run.parent if run.is_file() else run
    meta = RunFolder(folder).run_json
    if not meta.is_file():
        raise InputError("not a run folder (no run.json)", file=folder)
    try:
        spec = RunSpec(**json.loads(meta.read_text())["spec"])
        if not isinstance(spec.dataset, str) or not isinstance(spec.model, str):
            raise TypeError("dataset and model must be strings")
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"unreadable run.json ({excerpt(str(err), 100)})", file=meta) from None
    ckpt = run if run.is_file() else RunFolder(folder).best_ckpt
    if not ckpt.is_file():
        raise InputError("no best.ckpt: train the run first", file=folder)
    return spec, ckpt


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
    spec, ckpt = load_run(run)
    if data is None and not Path(spec.dataset).is_absolute():
        # Written before run.json held resolved paths: relative to an unknown folder.
        raise InputError(
            f"run.json names its data set by the relative path {excerpt(spec.dataset)}, "
            "which may mean another data set from here; pass --data",
            file=Path(run),
        )
    folder = Path(run if Path(run).is_dir() else Path(run).parent)
    if out:
        dest = Path(out)
    elif data is None:
        dest = folder
    else:  # never overwrite the run's own test results with another data set's
        dest = RunFolder(folder).external(Path(data).name.removesuffix(".zip")).path
    # Written elsewhere, the run is read under its lock shared: never mid-training.
    reading = nullcontext() if dest.resolve() == folder.resolve() else reading_folder(folder)
    # The output folder first: a bad --out fails before the model and the data load.
    with reading, own_folder(dest) as dest:
        from brakedist.train.checkpoint import load_checkpoint  # Lightning: only now

        module, meta = load_checkpoint(ckpt)
        return _evaluate(spec, module, meta, data, dest, progress)


def _evaluate(spec: RunSpec, module, meta: dict, data, dest: Path, progress: bool) -> dict:
    """evaluate_run's body, inside the output folder's lock."""
    from brakedist.train.checkpoint import predict  # Lightning: only now

    contract = meta.get("contract", {})
    length = spec.resolved_length()
    ds = load_dataset(data or spec.dataset, progress=progress, min_window=length)
    fs = float(contract.get("sample_rate", ds.sample_rate))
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
    pred = predict(module, gather(ds, table))
    m = score(ds, table, pred)
    m.update(
        model=spec.model,
        protocol=spec.protocol if data is None else "external",
        fold=spec.fold,
        length=length,
        data=str(Path(data).resolve()) if data else spec.dataset,
    )
    refs = _references(spec, ds, table, data, progress)
    if refs:
        m["references"] = {name: score(ds, table, p) for name, p in refs.items()}
    write_json(RunFolder(dest).metrics_json, m)
    write_predictions(RunFolder(dest).predictions_csv, ds, table, pred)
    return m


def _references(spec: RunSpec, ds: Dataset, table: WindowTable, data, progress: bool) -> dict:
    """The reference rows on the scored windows, fitted on the run's own training windows:
    the training mean, the nominal-speed table, the measured-speed fit (with a speed
    channel) and the oracle (with truth.csv). Empty where the run's data set is gone."""
    if data is None:
        return reference_predictions(ds, split_for(ds, spec))
    try:
        train_ds = load_dataset(spec.dataset, progress=progress)
    except (InputError, OSError):
        return {}  # the run's own data set moved: no training labels to fit them on
    return references_with_mean(train_ds, split_for(train_ds, spec).train, ds, table)
