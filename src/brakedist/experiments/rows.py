"""The results table's model rows, one protocol at a time: what the row stages compute.

``reference_rows``: the references, MiniRocket and the order tracker, which fit in seconds;
``model_fold``: one model's training run on one fold; ``model_rows``: its row over the
protocol's folds; ``ensemble_rows``: the
mean of our models' predictions.
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from brakedist.data.dataset import Dataset
from brakedist.data.splits import Split
from brakedist.data.windows import WindowTable, gather, union_tables
from brakedist.experiments.fresh import LENGTH
from brakedist.experiments.fresh_intervals import read_oof
from brakedist.experiments.peer import fit_peer, peer_predict
from brakedist.experiments.profiles import ModelPlan
from brakedist.experiments.runs import train_run
from brakedist.experiments.scoring import reference_predictions, score
from brakedist.experiments.speed import fusion_predict, speed_rmse_mph
from brakedist.experiments.stages import Context, DataResult, FoldResult, Oof, RowsResult
from brakedist.experiments.summary import (
    CONTEXT_NOTE,
    FUSION_NOTE,
    ORDERTRACK_NOTE,
    REFERENCE_NOTE,
    TRACKERS,
    model_row,
)
from brakedist.models.contract import fit_windows
from brakedist.models.ordertrack import OrderTracker
from brakedist.pool import default_workers, imap_ordered
from brakedist.results import ModelRow, from_plain


def _typed(rows: list[dict]) -> list[ModelRow]:
    return [from_plain(ModelRow, row, f"row {row['model']}") for row in rows]


@dataclass
class _Folds:
    """Each reference row's fold metrics, and the out-of-fold predictions, fold by fold."""

    protocol: str
    metrics: dict[str, list[dict]] = field(default_factory=dict)
    oof: Oof = field(default_factory=dict)
    speed_rmse: dict[str, list[float]] = field(default_factory=dict)
    track_s: dict[str, float] = field(default_factory=dict)

    def add(self, name: str, fold: int, split: Split, ds: Dataset, pred: np.ndarray) -> None:
        self.metrics.setdefault(name, []).append(score(ds, split.test, pred))
        if self.protocol == "session":
            self.oof.setdefault(name, {})[fold] = (split.test.session, pred)


TRACKER_NOTES = {"ordertrack": ORDERTRACK_NOTE, "ordertrack+context": CONTEXT_NOTE}


#: What every tracker job of a protocol reads (set once in each worker by ``_share``).
_SHARED: dict[str, Dataset] = {}


def _share(ds: Dataset) -> None:
    _SHARED["ds"] = ds


def _fit_tracker(job: tuple[str, Split, Path]) -> tuple[OrderTracker, dict, float]:
    """One tracker of one fold: fitted on the fold's training and validation sessions (no
    hyperparameter is chosen on validation windows, so the tracker learns from both, never
    the test sessions), its test windows read, saved; with its wall time."""
    name, split, path = job
    ds, t = _SHARED["ds"], time.time()
    tracker = fit_windows(name, ds, union_tables(split.train, split.val))
    det = tracker.predict_details(gather(ds, split.test, tracker.context_samples))
    tracker.save(path)
    return tracker, det, time.time() - t


def _tracker_folds(ctx: Context, ds: Dataset, acc: _Folds, splits: dict[int, Split]) -> dict:
    """Each tracker of each fold (and ordertrack's fusion with a speed channel), the fits
    side by side in a pool (each is one process's NumPy work; the figures do not depend on
    it), the costliest tracker's first; the last fold's trackers."""
    keys = [(name, fold) for name in reversed(TRACKERS) for fold in splits]
    jobs = [(n, splits[f], ctx.folder.run(n, acc.protocol, f).ordertrack_npz) for n, f in keys]
    workers = default_workers()
    fits = imap_ordered(_fit_tracker, jobs, workers, initializer=_share, initargs=(ds,))
    got = dict(zip(keys, fits, strict=True))
    trackers = {}
    for fold, split in splits.items():
        for name in TRACKERS:
            tracker, det, seconds = got[name, fold]
            acc.add(name, fold, split, ds, det["distance_ft"])
            fp = fusion_predict(tracker, ds, split.test, det) if name == "ordertrack" else None
            if fp is not None:
                acc.add("ordertrack+speed", fold, split, ds, fp)
            rm = speed_rmse_mph(ds, split.test, det["speed_mps"])
            if rm is not None:
                acc.speed_rmse.setdefault(name, []).append(rm)
            acc.track_s[name] = acc.track_s.get(name, 0.0) + seconds
            trackers[name] = tracker
    _SHARED.clear()
    return trackers


def _reference_table(ctx: Context, acc: _Folds, n_folds: int, tracker) -> list[dict]:
    """The rows in the table's order: references, MiniRocket, the tracker, its fusion."""
    protocol = acc.protocol
    rows = []
    refs = {k: v for k, v in acc.metrics.items() if k not in _NOT_REFERENCES}
    for name, folds_m in refs.items():
        rows.append(model_row(name, "reference", protocol, folds_m, REFERENCE_NOTE.get(name, "")))
    if "minirocket" in acc.metrics:
        note = "aeon MiniRocketRegressor"
        rows.append(model_row("minirocket", "peer", protocol, acc.metrics["minirocket"], note))
    else:
        ctx.console.log("minirocket row skipped: aeon is not installed (pip install aeon)")
    for name in TRACKERS:
        row = model_row(name, "ours", protocol, acc.metrics[name], TRACKER_NOTES[name])
        row["seconds"] = acc.track_s[name]
        row["macs_per_window"] = tracker[name].macs_per_window(LENGTH)
        if acc.speed_rmse.get(name):
            row["speed_rmse_mph"] = float(np.mean(acc.speed_rmse[name]))
        rows.append(row)
        ctx.console.log(
            f"{protocol:7s} {name:18s} MAE {row['mae_ft_mean']:.2f} "
            f"+- {row['mae_ft_std']:.2f} ft ({acc.track_s[name]:.0f} s)"
        )
    fused = acc.metrics.get("ordertrack+speed", [])
    if len(fused) == n_folds:
        rows.append(model_row("ordertrack+speed", "fusion", protocol, fused, FUSION_NOTE))
    return rows


_NOT_REFERENCES = ("minirocket", *TRACKERS, "ordertrack+speed")


def reference_rows(ctx: Context, data: DataResult, protocol: str) -> RowsResult:
    """The reference rows, MiniRocket and the order tracker of one protocol."""
    t = time.time()
    ds = ctx.dataset(data)
    acc = _Folds(protocol)
    folds = ctx.folds(protocol)
    splits = {fold: ctx.split(data, protocol, fold) for fold in folds}
    for fold, split in splits.items():
        for name, pred in reference_predictions(ds, split).items():
            acc.add(name, fold, split, ds, pred)
        model = fit_peer(ds, split, ctx.seed)
        if model is not None:
            acc.add("minirocket", fold, split, ds, peer_predict(model, gather(ds, split.test)))
            if protocol == "session":
                ctx.peers[fold] = model
    tracker = _tracker_folds(ctx, ds, acc, splits)
    rows = _reference_table(ctx, acc, len(folds), tracker)
    return RowsResult(_typed(rows), time.time() - t, oof=acc.oof)


def _plan_note(plan: ModelPlan) -> str:
    note = f"preset {plan.preset}"
    if plan.overrides:
        note += f", {plan.overrides}"
    if plan.max_train_windows:
        note += f", at most {plan.max_train_windows} training windows"
    if len(plan.protocols) == 1:
        note += f"; trained under the {plan.protocols[0]} protocol only in this profile"
    return note


def model_fold(
    ctx: Context, data: DataResult, plan: ModelPlan, protocol: str, fold: int
) -> FoldResult:
    """One fold of a model's row: its training run (and one per extra seed), scored."""
    t = time.time()
    ds = ctx.dataset(data)
    spec = ctx.spec(data.data, protocol, fold, plan)
    fold_dir = ctx.folder.run(plan.name, protocol, fold)
    runs = [(spec, fold_dir.path)] + [
        (
            replace(spec, overrides={**spec.overrides, "seed": extra}),
            fold_dir.seed_member(extra).path,
        )
        for extra in plan.ensemble_seeds
    ]
    metrics: dict = {}
    train_s, reused = 0.0, 0
    for i, (s, path) in enumerate(runs):
        m = train_run(s, path, ds=ds, progress=False, reuse=ctx.resume)
        train_s += float(m.get("train_seconds", 0.0))
        reused += bool(m.pop("reused", False))
        if i == 0:
            metrics = m
    oof: Oof = {}
    got = read_oof(ds, fold_dir.predictions_csv)
    if protocol == "session" and got is not None:
        oof[plan.name] = {fold: got}
    return FoldResult(metrics, time.time() - t, train_s, reused, oof)


def model_rows(ctx: Context, plan: ModelPlan, protocol: str, folds: list[FoldResult]) -> RowsResult:
    """One model's row of one protocol, from its fold stages' results."""
    oof: Oof = {}
    for got in folds:
        for name, by_fold in got.oof.items():
            oof.setdefault(name, {}).update(by_fold)
    note = _plan_note(plan)
    precisions = sorted({str(f.metrics["precision"]) for f in folds if f.metrics.get("precision")})
    if precisions:
        note += f"; precision {', '.join(precisions)}"
    row = model_row(plan.name, plan.kind, protocol, [f.metrics for f in folds], note)
    row["seconds"] = float(sum(f.seconds for f in folds))
    ctx.console.log(
        f"{protocol:7s} {plan.name:13s} MAE {row['mae_ft_mean']:.2f} "
        f"+- {row['mae_ft_std']:.2f} ft ({row['seconds']:.0f} s)"
    )
    train_s = float(sum(f.train_s for f in folds))
    return RowsResult(_typed([row]), row["seconds"], train_s, sum(f.reused for f in folds), oof)


def _members(ctx: Context, protocol: str, fold: int, plans: list[ModelPlan]) -> list:
    """Each plan's run with the profile's seed plus its ``ensemble_seeds`` runs."""
    members = []
    for plan in plans:
        fold_dir = ctx.folder.run(plan.name, protocol, fold)
        members += [fold_dir, *(fold_dir.seed_member(s) for s in plan.ensemble_seeds)]
    return members


def ensemble_rows(ctx: Context, data: DataResult, protocol: str) -> RowsResult:
    """Our models' window predictions averaged (same split, same windows) and scored.

    No row where a member read other windows (another length) or there are no models of
    ours.
    """
    t = time.time()
    ds = ctx.dataset(data)
    plans = [p for p in ctx.prof.models if p.kind == "ours" and protocol in p.protocols]
    by_file = {e.file: i for i, e in enumerate(ds.entries)}
    scored, oof = [], {}
    for fold in ctx.folds(protocol) if plans else ():
        preds, keys = [], None
        for member in _members(ctx, protocol, fold, plans):
            with open(member.predictions_csv) as fh:
                got = list(csv.DictReader(fh))
            k = [(r["file"], int(r["window_start"])) for r in got]
            if keys is not None and k != keys:
                return RowsResult([], time.time() - t)
            keys = k
            preds.append([float(r["prediction_ft"]) for r in got])
        table = WindowTable(
            np.array([by_file[f] for f, _ in keys], dtype=np.int64),
            np.array([s for _, s in keys], dtype=np.int64),
            0,
        )
        scored.append(score(ds, table, np.mean(preds, axis=0)))
        if protocol == "session":
            oof.setdefault("ours_ensemble", {})[fold] = (table.session, np.mean(preds, axis=0))
    if not scored:
        return RowsResult([], time.time() - t)
    note = "mean of our models' predictions per window (every training seed)"
    row = model_row("ours_ensemble", "ours", protocol, scored, note)
    return RowsResult(_typed([row]), time.time() - t, oof=oof)
