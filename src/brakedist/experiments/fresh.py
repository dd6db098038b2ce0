"""Fresh sessions: a large set of the same car, scored with every session fold's models.

Fifty sessions are too few to steer by (docs/evaluation.md), so every session-protocol fold
model is also scored on a large fresh set of the *same car* (another ``--seed``, the same
``--car-seed``) that no training, selection or tuning touched. Intervals are a bootstrap
over fresh sessions (windows of one session are correlated, so sessions are resampled).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from brakedist.data.dataset import Dataset, load_dataset
from brakedist.data.layout import PAPER_LENGTH
from brakedist.data.windows import WindowTable, build_windows, gather, labels_for, union_tables
from brakedist.errors import InputError
from brakedist.experiments.peer import peer_predict
from brakedist.experiments.profiles import Profile
from brakedist.experiments.scoring import references_on
from brakedist.experiments.speed import fusion_predict, speed_rmse_mph, speed_scale
from brakedist.experiments.summary import FRESH_NOTE
from brakedist.io import atomic_write
from brakedist.models.ordertrack import OrderTracker
from brakedist.models.ordertrack.vehicle_check import apply_vehicle_check
from brakedist.models.registry import model_info
from brakedist.pool import default_workers, imap_ordered
from brakedist.runfolder import ReproductionFolder, RunSpec, split_for
from brakedist.sim import ProtocolConfig, simulate_dataset
from brakedist.sim.params import SimParams, params_from_tables
from brakedist.stats.bootstrap import bootstrap
from brakedist.train.checkpoint import load_checkpoint, predict

LENGTH = PAPER_LENGTH  # every fresh row uses the paper's window length


def fresh_config(data: Path, prof: Any, seed: int, fresh_seed: int | None):
    """The protocol of a fresh set of the data set's car, or None (not simulated by us).

    Args:
        data: the data set (its simulation.json names the car).
        prof: the reproduction's ``profiles.Profile`` (its fresh-set size).
        seed: the data set's seed.
        fresh_seed: the fresh set's seed (None: ``seed + 1000``).
    """
    recipe = Path(data) / "simulation.json"
    try:
        saved = json.loads(recipe.read_text())["protocol"]
    except (OSError, ValueError, KeyError):
        return None
    car = saved.get("car_seed")
    car = saved.get("seed", seed) if car is None else car
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()}
    fields.update(
        seed=seed + 1000 if fresh_seed is None else fresh_seed,
        car_seed=car,
        sessions_per_surface=prof.fresh_sessions_per_surface,
    )
    if fields["seed"] == saved.get("seed"):
        raise InputError("--fresh-seed must differ from the data set's seed")
    return ProtocolConfig(**fields)


def fresh_params(data: Path) -> SimParams:
    """The physics the data set was simulated with (its simulation.json ``params``).

    A fresh set of the same car must have the same physics as well as the same car seed:
    a set simulated with ``--params`` gets fresh sessions from those parameters, not from
    the defaults. Tables or fields a recipe lacks (written before they existed) are the
    defaults.

    Args:
        data: the data set folder.

    Raises:
        InputError: a ``params`` table that is not a valid parameter set.
    """
    recipe = Path(data) / "simulation.json"
    try:
        saved = json.loads(recipe.read_text()).get("params", {})
    except (OSError, ValueError, AttributeError):
        return SimParams()
    return params_from_tables(saved, str(recipe))


@dataclass(frozen=True)
class FreshRequest:
    """What the fresh-sessions evaluation scores, and where.

    Attributes:
        ds: the reproduction's data set (its session folds' training windows).
        data: its folder (simulation.json names the car).
        out: the reproduction folder (the fresh set goes to its ``fresh_data``).
        prof: the reproduction's profile (fresh-set size, folds, model rows).
        seed: the data set's seed (also the bootstrap's).
        fresh_seed: the fresh set's seed (None: ``seed + 1000``).
        progress: progress bars while simulating.
    """

    ds: Dataset
    data: str
    out: Path
    prof: Profile
    seed: int
    fresh_seed: int | None = None
    progress: bool = False


@dataclass
class FreshPredictions:
    """The fresh windows and every model's predictions on them, per session fold.

    What the intervals stage measures coverage on; saved beside the stage's result.
    """

    label: np.ndarray
    session: np.ndarray
    surface: np.ndarray
    file: np.ndarray
    pred: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """The form ``intervals.interval_stage`` reads."""
        return {
            "label": self.label,
            "session": self.session,
            "surface": self.surface,
            "file": self.file,
            "pred": self.pred,
        }

    def save(self, path: Path) -> None:
        """Write the arrays to one .npz (``pred/MODEL/FOLD`` keys for the predictions)."""
        # "files", not "file": np.savez takes its path as ``file``.
        arrays = {"label": self.label, "session": self.session, "surface": self.surface}
        arrays["files"] = self.file
        for name, by_fold in self.pred.items():
            arrays.update({f"pred/{name}/{f}": v for f, v in by_fold.items()})
        atomic_write(path, lambda fh: np.savez(fh, **arrays))

    @classmethod
    def load(cls, path: Path) -> FreshPredictions:
        """Read what :meth:`save` wrote."""
        with np.load(path, allow_pickle=False) as z:
            pred: dict[str, dict[int, np.ndarray]] = {}
            for key in z.files:
                if key.startswith("pred/"):
                    _, name, fold = key.rsplit("/", 2)
                    pred.setdefault(name, {})[int(fold)] = z[key]
            return cls(z["label"], z["session"], z["surface"], z["files"], pred)


@dataclass
class _Scores:
    """Every model's absolute errors on the fresh windows, fold by fold."""

    y: np.ndarray
    errs: dict[str, list[np.ndarray]] = field(default_factory=dict)
    kinds: dict[str, str] = field(default_factory=dict)
    macs: dict[str, int] = field(default_factory=dict)
    pred: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)
    # Each tracker's own diagnostics, one per fold: speed RMSE, scale error, vehicle check.
    speed: dict[str, list] = field(default_factory=dict)
    scale: dict[str, list[dict]] = field(default_factory=dict)
    vehicle: dict[str, list[dict]] = field(default_factory=dict)

    def add(self, name: str, kind: str, fold: int, pred: np.ndarray) -> None:
        pred = np.asarray(pred, float)
        self.errs.setdefault(name, []).append(np.abs(pred - self.y))
        self.kinds[name] = kind
        self.pred.setdefault(name, {})[fold] = pred


@dataclass(frozen=True)
class _FreshSet:
    """The fresh windows: the set, its window table, the windows (g) and their labels."""

    fds: Dataset
    table: WindowTable
    x: np.ndarray
    _with_context: dict = field(default_factory=dict)

    def context(self, samples: int) -> np.ndarray:
        """The windows with ``samples`` of context before each (cut once)."""
        if samples not in self._with_context:
            self._with_context[samples] = gather(self.fds, self.table, samples)
        return self._with_context[samples]


#: What every fresh read of a tracker reads (set once in each worker by ``_share``).
_SHARED: dict[str, Any] = {}


def _share(trackers: dict[str, dict[int, OrderTracker]], fresh: _FreshSet) -> None:
    _SHARED.update(trackers=trackers, fresh=fresh)


def _read(key: tuple[str, int]) -> tuple[dict, dict]:
    """One fold's tracker on the fresh windows: its details after the vehicle check (the
    fresh set is one vehicle's windows, so the check judges them all) and the verdict."""
    name, fold = key
    tracker, fresh = _SHARED["trackers"][name][fold], _SHARED["fresh"]
    x = fresh.x if not tracker.context_samples else fresh.context(tracker.context_samples)
    return apply_vehicle_check(tracker.predict_details(x), tracker.config)


def tracker_reads(
    trackers: dict[str, dict[int, OrderTracker]], fresh: _FreshSet
) -> dict[tuple[str, int], tuple[dict, dict]]:
    """Every fold's trackers on the fresh windows, side by side in a pool (each read is one
    process's NumPy work; the figures do not depend on it), the costliest tracker's first.
    The windows with each context are cut here, before the workers fork, so that they
    share them instead of each cutting its own."""
    for by_fold in trackers.values():
        for tracker in by_fold.values():
            if tracker.context_samples:
                fresh.context(tracker.context_samples)
    keys = [(name, fold) for name in reversed(list(trackers)) for fold in trackers[name]]
    try:
        got = imap_ordered(_read, keys, default_workers(), initializer=_share,
                           initargs=(trackers, fresh))  # fmt: skip
        return dict(zip(keys, got, strict=True))
    finally:
        _SHARED.clear()


def _tracker_rows(
    scores: _Scores,
    fold: int,
    name: str,
    tracker: OrderTracker,
    fresh: _FreshSet,
    read: tuple[dict, dict],
) -> None:
    """A tracker (and ordertrack's fusion with a speed channel) of one fold, from its read
    (:func:`tracker_reads`)."""
    det, verdict = read
    scores.vehicle.setdefault(name, []).append(verdict)
    scores.add(name, "ours", fold, det["distance_ft"])
    fused = fusion_predict(tracker, fresh.fds, fresh.table, det) if name == "ordertrack" else None
    if fused is not None:
        scores.add("ordertrack+speed", "fusion", fold, fused)
    scores.macs[name] = tracker.macs_per_window(LENGTH)["total"]
    scores.speed.setdefault(name, []).append(
        speed_rmse_mph(fresh.fds, fresh.table, det["speed_mps"])
    )
    sc = speed_scale(fresh.fds, fresh.table, det["speed_mps"], ~det["fallback"]) or {}
    if sc and tracker.scale_se is not None:
        sc["speed_scale_se_pct"] = 100 * tracker.scale_se
    scores.scale.setdefault(name, []).append(sc)


def _network_rows(scores: _Scores, fold: int, req: FreshRequest, fresh: _FreshSet) -> None:
    """Every trained network of one fold that reads the paper's length, and our ensemble."""
    members = []
    for plan in req.prof.models:
        if "session" not in plan.protocols:
            continue  # not trained under the session protocol in this profile
        fold_dir = ReproductionFolder(req.out).run(plan.name, "session", fold)
        module, meta = load_checkpoint(fold_dir.best_ckpt)
        if int(meta.get("length", 0)) != LENGTH:
            continue  # resnet2d reads 10,000-sample windows: not these windows
        pred = predict(module, fresh.x)
        scores.add(plan.name, plan.kind, fold, pred)
        scores.macs[plan.name] = model_info(plan.name).macs
        if plan.kind == "ours":
            members.append(pred)
            for extra in plan.ensemble_seeds:
                m, _ = load_checkpoint(fold_dir.seed_member(extra).best_ckpt)
                members.append(predict(m, fresh.x))
    if members:
        scores.add("ours_ensemble", "ours", fold, np.mean(members, axis=0))


def _score_fold(
    scores: _Scores, fold: int, req: FreshRequest, folds, fresh: _FreshSet, reads: dict
) -> None:
    """Every model of one session fold on the fresh windows, in the table's row order (the
    trackers' from ``reads``, :func:`tracker_reads`)."""
    spec = RunSpec(
        dataset=req.data,
        model="linear",
        protocol="session",
        fold=fold,
        length=LENGTH,
        seed=req.seed,
        k=req.prof.k,
    )
    split = split_for(req.ds, spec)
    train = union_tables(split.train, split.val)
    for name, pred in references_on(req.ds, train, fresh.fds, fresh.table).items():
        scores.add(name, "reference", fold, pred)
    for name, by_fold in folds.trackers.items():
        _tracker_rows(scores, fold, name, by_fold[fold], fresh, reads[name, fold])
    cap = req.prof.fresh_peer_folds
    if fold in folds.peers and (cap is None or len(scores.errs.get("minirocket", ())) < cap):
        scores.add("minirocket", "peer", fold, peer_predict(folds.peers[fold], fresh.x))
    _network_rows(scores, fold, req, fresh)


def _fresh_rows(scores: _Scores, session: np.ndarray, seed: int) -> list[dict]:
    """One row per model: its bootstrap MAE and ratio to the oracle, the tracker's speed."""
    oracle = np.mean(scores.errs["oracle"], axis=0) if "oracle" in scores.errs else None
    rows = []
    for name, e in scores.errs.items():
        row = {
            "model": name,
            "kind": scores.kinds[name],
            "macs_per_window": scores.macs.get(name),
            "n_fold_models": len(e),
        }
        row.update(bootstrap(np.stack(e), oracle, session, seed=seed))
        if name in scores.speed and scores.speed[name][0] is not None:
            row["speed_rmse_mph"] = float(np.mean(scores.speed[name]))
            scale, vehicle = scores.scale[name], scores.vehicle[name]
            for key in set.intersection(*(set(sc) for sc in scale)):
                row[key] = float(np.mean([sc[key] for sc in scale]))
            row["vehicle_ood_share"] = float(np.mean([v["ood_share"] for v in vehicle]))
            row["vehicle_refits"] = sum(bool(v["refit"]) for v in vehicle)
        rows.append(row)
    return rows


@dataclass(frozen=True)
class FoldModels:
    """The session-protocol fold models that are not run folders: fold -> fitted model."""

    trackers: dict[str, dict[int, OrderTracker]]  # tracker name -> fold -> fitted
    peers: dict[int, Any]


def fresh_evaluation(
    req: FreshRequest, folds: FoldModels, console: Console
) -> tuple[dict | None, FreshPredictions | None]:
    """Score every session-protocol fold model on a large fresh set of the same car.

    Args:
        req: the data set, profile, seeds and folders.
        folds: the fold trackers and MiniRocket models (the networks are read from their
            run folders).
        console: where the rows are logged.

    Returns:
        The ``fresh`` section of results.json and the predictions it was computed from;
        ``(None, None)`` where the data set was not simulated here (no car to draw from).
    """
    cfg = fresh_config(Path(req.data), req.prof, req.seed, req.fresh_seed)
    if cfg is None:
        console.log("fresh-set evaluation skipped: the data set was not simulated here")
        return None, None
    fresh_dir = ReproductionFolder(req.out).fresh_data
    params = fresh_params(Path(req.data))
    if not simulated_with(fresh_dir, cfg, params):
        console.log(f"simulating {2 * cfg.sessions_per_surface} fresh sessions into {fresh_dir}")
        simulate_dataset(fresh_dir, cfg, params, progress=req.progress, force=True)
    fds = load_dataset(fresh_dir)
    ft = build_windows(fds, range(fds.n_sessions), LENGTH, hop=LENGTH)
    fresh = _FreshSet(fds, ft, gather(fds, ft))
    scores = _Scores(labels_for(fds, ft).astype(float))
    reads = tracker_reads(folds.trackers, fresh)  # the session folds' trackers, each fold
    for fold in req.prof.session_folds:
        _score_fold(scores, fold, req, folds, fresh, reads)
    rows = _fresh_rows(scores, ft.session, req.seed)
    for row in rows:
        console.log(
            f"fresh   {row['model']:13s} MAE {row['mae_ft']:.2f} ft "
            f"[{row['mae_ci'][0]:.2f}, {row['mae_ci'][1]:.2f}]"
        )
    section = {
        "data": str(fresh_dir),
        "seed": cfg.seed,
        "car_seed": cfg.car_seed,
        "n_sessions": fds.n_sessions,
        "n_windows": len(ft),
        "length": LENGTH,
        "folds": list(req.prof.session_folds),
        "note": FRESH_NOTE,
        "rows": rows,
    }
    files = np.array([fds.entries[s].file for s in ft.session.tolist()])
    preds = FreshPredictions(scores.y, ft.session, fds.surfaces[ft.session], files, scores.pred)
    return section, preds


def simulated_with(data: Path, cfg, params: SimParams | None = None) -> bool:
    """Whether ``data`` holds a complete data set simulated with exactly this protocol and
    these physics parameters (None: the defaults).

    A field the saved recipe lacks (written before the field existed) counts as its
    default: every new protocol or parameter field defaults to what the simulator did
    before it.
    """

    recipe = data / "simulation.json"
    if not (data / "data_entry.csv").is_file() or not recipe.is_file():
        return False
    try:
        whole = json.loads(recipe.read_text())
        saved = whole["protocol"]
        tables = whole.get("params", {})
    except (ValueError, KeyError, AttributeError):
        return False
    if not isinstance(saved, dict):
        return False
    defaults = json.loads(json.dumps(asdict(ProtocolConfig()), default=list))
    if {**defaults, **saved} != json.loads(json.dumps(asdict(cfg), default=list)):
        return False
    try:  # parsed as fresh_params does, from the recipe already read
        return params_from_tables(tables, str(recipe)) == (params or SimParams())
    except InputError:
        return False
