"""Fresh sessions, the order tracker's rows, bootstrap intervals and the robustness table.

Fifty sessions are too few to steer by (docs/evaluation.md), so every session-protocol fold
model is also scored on a large fresh set of the *same car* (another ``--seed``, the same
``--car-seed``) that no training, selection or tuning touched. Intervals are a bootstrap
over fresh sessions (windows of one session are correlated, so sessions are resampled).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from brakedist.data.contract import PAPER_LENGTH
from brakedist.data.dataset import Dataset, load_dataset
from brakedist.data.windows import WindowTable, build_windows, gather, labels_for, union_tables
from brakedist.errors import InputError
from brakedist.experiments.peer import peer_predict
from brakedist.experiments.results import FRESH_NOTE
from brakedist.experiments.scoring import references_on
from brakedist.models.ordertrack import OrderTracker
from brakedist.models.ordertrack.vehicle_check import apply_vehicle_check
from brakedist.models.registry import model_info
from brakedist.runfolder import ReproductionFolder, RunSpec, split_for
from brakedist.sim import ProtocolConfig, simulate_dataset
from brakedist.sim.params import SimParams, params_from_tables
from brakedist.stats.bootstrap import bootstrap
from brakedist.train.checkpoint import load_checkpoint, predict
from brakedist.units import MPH

LENGTH = PAPER_LENGTH  # every fresh row uses the paper's window length


def fusion_predict(tracker: OrderTracker, ds: Dataset, table: WindowTable, det: dict):
    """``ordertrack+speed``'s distances on a set's windows; None where the tracker has no
    fusion (fitted without a speed channel) or the set has no speed channel.

    Args:
        tracker: the fitted tracker (its ``speed_fusion``).
        ds: the data set of the windows.
        table: its windows.
        det: the tracker's ``predict_details`` on those windows.
    """
    vm = ds.measured_speeds_mph[table.session]
    if tracker.speed_fusion is None or not np.isfinite(vm).all():
        return None
    return tracker.fused_distance(det, vm)


def true_speeds(ds: Dataset, table: WindowTable) -> np.ndarray | None:
    """Each window's exact speed from truth.csv (m/s), for scoring only; None without it."""
    if not ds.truth:
        return None
    return np.array([ds.truth[ds.entries[s].file].speed_mps for s in table.session])


def speed_rmse_mph(ds: Dataset, table: WindowTable, speed_mps: np.ndarray) -> float | None:
    """RMSE of a speed estimate against truth.csv, mph (None without truth)."""
    vt = true_speeds(ds, table)
    if vt is None or len(vt) == 0:
        return None
    return float(np.sqrt(np.mean((np.asarray(speed_mps) - vt) ** 2)) / MPH)


def speed_scale(
    ds: Dataset, table: WindowTable, speed_mps: np.ndarray, trusted: np.ndarray | None = None
) -> dict | None:
    """A speed estimate's common scale error and what is left after it, against truth.csv.

    Args:
        ds: the data set of the windows.
        table: its windows.
        speed_mps: (N,) the estimate, m/s.
        trusted: (N,) True where the estimate is the tracker's fine speed (not its
            ``fallback``): the common factor is the one the nominal column pinned, and a
            window on the coarse speed does not carry it; None: every window.

    Returns:
        ``speed_scale_error_pct``: 100 x the mean log ratio of estimate to truth over the
        trusted windows (a common factor, as the nominal column's pin leaves it);
        ``speed_rmse_rescaled_mph``: the RMSE over every window once that factor is divided
        out. None without truth (or with no trusted window).
    """
    vt = true_speeds(ds, table)
    if vt is None or len(vt) == 0:
        return None
    lr = np.log(np.asarray(speed_mps, float) / vt)
    keep = np.ones(len(lr), bool) if trusted is None else np.asarray(trusted, bool)
    if not keep.any():
        return None
    common = lr[keep].mean()
    rescaled = np.asarray(speed_mps, float) * np.exp(-common)
    return {
        "speed_scale_error_pct": float(100 * common),
        "speed_rmse_rescaled_mph": float(np.sqrt(np.mean((rescaled - vt) ** 2)) / MPH),
    }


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


def fresh_evaluation(
    ds, data, out, prof, seed, fresh_seed, trackers, peers, console, progress, keep=None
):
    """Score every session-protocol fold model on a large fresh set of the same car.

    ``prof`` is the reproduction's ``profiles.Profile``; ``trackers`` and ``peers`` map a
    session fold to its fitted order tracker and MiniRocket. ``keep``, a dict, receives
    the fresh windows' ``label``, ``session``, ``surface``, ``file`` and every model's
    predictions ``pred[name][fold]`` (the intervals stage measures coverage on them).
    """
    cfg = fresh_config(data, prof, seed, fresh_seed)
    if cfg is None:
        console.log("fresh-set evaluation skipped: the data set was not simulated here")
        return None
    fresh_dir = ReproductionFolder(out).fresh_data
    params = fresh_params(data)
    if not simulated_with(fresh_dir, cfg, params):
        console.log(f"simulating {2 * cfg.sessions_per_surface} fresh sessions into {fresh_dir}")
        simulate_dataset(fresh_dir, cfg, params, progress=progress, force=True)
    fds = load_dataset(fresh_dir)
    ft = build_windows(fds, range(fds.n_sessions), LENGTH, hop=LENGTH)
    xf = gather(fds, ft)
    y = labels_for(fds, ft).astype(float)
    if keep is not None:
        keep.update(label=y, session=ft.session, surface=fds.surfaces[ft.session], pred={})
        keep["file"] = np.array([fds.entries[s].file for s in ft.session.tolist()])

    errs: dict[str, list[np.ndarray]] = {}
    kinds: dict[str, str] = {}
    macs: dict[str, int] = {}
    speed = []
    scale: list[dict] = []
    vehicle: list[dict] = []

    def add(name, kind, pred):
        errs.setdefault(name, []).append(np.abs(np.asarray(pred, float) - y))
        kinds[name] = kind
        if keep is not None:  # ``fold``: the loop's current fold
            keep["pred"].setdefault(name, {})[fold] = np.asarray(pred, float)

    for fold in prof.session_folds:
        split = split_for(
            ds,
            RunSpec(
                dataset=data,
                model="linear",
                protocol="session",
                fold=fold,
                length=LENGTH,
                seed=seed,
                k=prof.k,
            ),
        )
        train = union_tables(split.train, split.val)
        for name, pred in references_on(ds, train, fds, ft).items():
            add(name, "reference", pred)
        # The fresh set is one vehicle's windows: the vehicle check judges them all.
        det, verdict = apply_vehicle_check(
            trackers[fold].predict_details(xf), trackers[fold].config
        )
        vehicle.append(verdict)
        add("ordertrack", "ours", det["distance_ft"])
        fused = fusion_predict(trackers[fold], fds, ft, det)
        if fused is not None:
            add("ordertrack+speed", "fusion", fused)
        macs["ordertrack"] = trackers[fold].macs_per_window(LENGTH)["total"]
        speed.append(speed_rmse_mph(fds, ft, det["speed_mps"]))
        sc = speed_scale(fds, ft, det["speed_mps"], ~det["fallback"]) or {}
        if sc and trackers[fold].scale_se is not None:
            sc["speed_scale_se_pct"] = 100 * trackers[fold].scale_se
        scale.append(sc)
        if fold in peers and (
            prof.fresh_peer_folds is None or len(errs.get("minirocket", ())) < prof.fresh_peer_folds
        ):
            add("minirocket", "peer", peer_predict(peers[fold], xf))
        members = []
        for plan in prof.models:
            fold_dir = ReproductionFolder(out).run(plan.name, "session", fold)
            module, meta = load_checkpoint(fold_dir.best_ckpt)
            if int(meta.get("length", 0)) != LENGTH:
                continue  # resnet2d reads 10,000-sample windows: not these windows
            pred = predict(module, xf)
            add(plan.name, plan.kind, pred)
            macs[plan.name] = model_info(plan.name).macs
            if plan.kind == "ours":
                members.append(pred)
                for extra in plan.ensemble_seeds:
                    m, _ = load_checkpoint(fold_dir.seed_member(extra).best_ckpt)
                    members.append(predict(m, xf))
        if members:
            add("ours_ensemble", "ours", np.mean(members, axis=0))
    oracle = np.mean(errs["oracle"], axis=0) if "oracle" in errs else None
    rows = []
    for name, e in errs.items():
        row = {
            "model": name,
            "kind": kinds[name],
            "macs_per_window": macs.get(name),
            "n_fold_models": len(e),
        }
        row.update(bootstrap(np.stack(e), oracle, ft.session, seed=seed))
        if name == "ordertrack" and speed[0] is not None:
            row["speed_rmse_mph"] = float(np.mean(speed))
            for key in set.intersection(*(set(sc) for sc in scale)):
                row[key] = float(np.mean([sc[key] for sc in scale]))
            row["vehicle_ood_share"] = float(np.mean([v["ood_share"] for v in vehicle]))
            row["vehicle_refits"] = sum(bool(v["refit"]) for v in vehicle)
        rows.append(row)
        console.log(
            f"fresh   {name:13s} MAE {row['mae_ft']:.2f} ft "
            f"[{row['mae_ci'][0]:.2f}, {row['mae_ci'][1]:.2f}]"
        )
    return {
        "data": str(fresh_dir),
        "seed": cfg.seed,
        "car_seed": cfg.car_seed,
        "n_sessions": fds.n_sessions,
        "n_windows": len(ft),
        "length": LENGTH,
        "folds": list(prof.session_folds),
        "note": FRESH_NOTE,
        "rows": rows,
    }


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
