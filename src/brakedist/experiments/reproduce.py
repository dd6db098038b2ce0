"""The full reproduction: data, sweep, reference rows, the paper's models and ours,
both protocols, one results table.
"""

from __future__ import annotations

import platform
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from brakedist.data.dataset import Dataset, load_dataset
from brakedist.errors import InputError
from brakedist.evaluate import summarize_folds
from brakedist.experiments.fresh import (
    LENGTH,
    ROBUSTNESS,
    bootstrap,
    fit_ordertrack,
    robustness,
    speed_rmse_mph,
)
from brakedist.experiments.runs import (
    RunSpec,
    reference_predictions,
    references_on,
    score,
    split_for,
    train_run,
    write_json,
    write_text_atomic,
)
from brakedist.experiments.sweep import run_sweep

# The paper's test L1 (its shuffled-window protocol). The linear baseline is only given
# as "about 1 ft worse" than both CNNs.
PAPER_FT = {"resnet1d": 3.79, "resnet2d": 3.19}
PAPER_NOTE = {"linear": "about 1 ft worse than the CNNs"}
LEAK_SENTENCE = (
    "The paper protocol shuffles overlapping windows before splitting, so windows of one "
    "session sit on both sides of the split and its test error is optimistic; the session "
    "protocol holds whole sessions out and is the honest figure."
)
ORDERTRACK_NOTE = (
    "speed by log-frequency order tracking, surface by band levels, d = a v + b v^2 per "
    "surface; fitted on training and validation sessions (no choice made on them)"
)
FRESH_NOTE = (
    "every session-protocol fold model scored on fresh sessions of the same car (another "
    "seed, same car seed) that no training, selection or tuning touched, on windows "
    "that do not overlap (hop L: overlapping windows add cost, not sessions); 95 % "
    "intervals are a bootstrap over fresh sessions"
)
REFERENCE_NOTE = {
    "mean": "training mean label",
    "nominal_speed": "training mean per surface and nominal speed",
    "oracle": "expected distance at the exact speed and surface (truth.csv): the floor",
}


@dataclass(frozen=True)
class ModelPlan:
    """One model row of a profile."""

    name: str
    kind: str  # baseline | paper | ours
    preset: str
    overrides: dict[str, Any] = field(default_factory=dict)
    max_train_windows: int | None = None
    # Extra training seeds (same split) whose runs join ``ours_ensemble`` only; the
    # model's own row is always the single run with the profile's seed.
    ensemble_seeds: tuple[int, ...] = ()


@dataclass(frozen=True)
class Profile:
    """How much work a reproduction does.

    Args:
        name: profile name.
        sim: ProtocolConfig fields for the simulated data set (when no data is given).
        k: folds of the session protocol.
        session_folds: which session folds to run.
        paper_folds: which shuffles of the paper protocol to run.
        sweep_lengths: sweep lengths (None: the paper's 21).
        sweep_preset: preset of the sweep's linear runs.
        sweep_overrides: its TrainConfig overrides.
        models: the model rows.
        note: what the profile is for.
        fresh_sessions_per_surface: sessions per surface of the fresh set of the same car
            (0: no fresh-set evaluation).
        robust_rows: names of the robustness rows (``fresh.ROBUSTNESS``) to run.
        robust_sessions: training and test sessions per surface of each robustness row.
        fresh_peer_folds: how many session folds' MiniRocket models are scored on the fresh
            set (None: every fold); its transform costs ~50 ms a window on one core.
    """

    name: str
    sim: dict[str, Any]
    k: int
    session_folds: tuple[int, ...]
    paper_folds: tuple[int, ...]
    sweep_lengths: tuple[int, ...] | None
    sweep_preset: str
    sweep_overrides: dict[str, Any]
    models: tuple[ModelPlan, ...]
    note: str
    fresh_sessions_per_surface: int = 50
    robust_rows: tuple[str, ...] = tuple(r.name for r in ROBUSTNESS)
    robust_sessions: tuple[int, int] = (12, 12)
    fresh_peer_folds: int | None = None


def _profiles() -> dict[str, Profile]:
    # The default profile's time goes to the paper's CNNs, the fresh set and the
    # robustness table; its ensemble is one seed of each of ours (three seeds tripled
    # their training: 628 s of the last three-seed default run's session rows).
    ours_one = (
        ModelPlan("specnet", "ours", "default"),
        ModelPlan("physnet", "ours", "default"),
    )
    ours = (
        ModelPlan("specnet", "ours", "default", ensemble_seeds=(1, 2)),
        ModelPlan("physnet", "ours", "default", ensemble_seeds=(1, 2)),
    )
    return {
        "quick": Profile(
            name="quick",
            sim={"sessions_per_surface": 5},
            k=5,
            session_folds=(0, 1),
            paper_folds=(0,),
            sweep_lengths=(1000, 6288),
            sweep_preset="quick",
            sweep_overrides={"epochs": 1},
            models=(
                ModelPlan("linear", "baseline", "quick", {"epochs": 1}),
                ModelPlan("resnet1d", "paper", "quick", {"epochs": 1}, 32),
                ModelPlan("resnet2d", "paper", "quick", {"epochs": 1}, 16),
                ModelPlan("specnet", "ours", "quick", {"epochs": 1}),
                ModelPlan("physnet", "ours", "quick", {"epochs": 1}),
            ),
            note="smoke test: tiny data, one epoch; the numbers mean nothing",
            fresh_sessions_per_surface=3,
            robust_rows=("baseline", "asphalt tread absent"),
            robust_sessions=(3, 3),
        ),
        "default": Profile(
            name="default",
            sim={},
            k=5,
            session_folds=(0, 1, 2, 3, 4),
            paper_folds=(0,),
            sweep_lengths=None,
            sweep_preset="default",
            sweep_overrides={"epochs": 8, "patience": 3, "batch_size": 128},
            models=(
                ModelPlan("linear", "baseline", "default", {"epochs": 20}),
                ModelPlan("resnet1d", "paper", "default", {"epochs": 8}, 400),
                ModelPlan("resnet2d", "paper", "default", {"epochs": 4}, 200),
                *ours_one,
            ),
            note="CPU budget (~20 min on 2 cores): the paper's CNNs get a few epochs on a "
            "subset of windows, so their rows are under-trained; ours train fully",
            fresh_peer_folds=2,
        ),
        "paper": Profile(
            name="paper",
            sim={},
            k=5,
            session_folds=(0, 1, 2, 3, 4),
            paper_folds=(0, 1, 2, 3, 4),
            sweep_lengths=None,
            sweep_preset="paper",
            sweep_overrides={},
            models=(
                ModelPlan("linear", "baseline", "paper"),
                ModelPlan("resnet1d", "paper", "paper"),
                ModelPlan("resnet2d", "paper", "paper"),
                ModelPlan("resnet1d_gap", "ours", "default"),
                *ours,
            ),
            note="the paper's full settings (SGD lr 5e-6, 100 epochs, all windows); "
            "meant for a GPU",
        ),
    }


PROFILES = _profiles()


def get_profile(name: str) -> Profile:
    """A profile by name (InputError for an unknown one).

    Args:
        name: quick, default or paper.
    """
    if name not in PROFILES:
        raise InputError(f"unknown profile {name!r}; choose one of {', '.join(PROFILES)}")
    return PROFILES[name]


def _fit_peer(ds: Dataset, split, seed: int):
    """aeon's MiniRocketRegressor fitted on the same training windows (None without aeon)."""
    try:
        from aeon.regression.convolution_based import MiniRocketRegressor
    except ImportError:
        return None
    from brakedist.data.windows import gather, labels_for

    model = MiniRocketRegressor(random_state=seed, n_jobs=1)
    model.fit(gather(ds, split.train).astype(np.float64), labels_for(ds, split.train))
    return model


def _peer_predict(model, x: np.ndarray) -> np.ndarray:
    return np.asarray(model.predict(np.asarray(x, np.float64)), dtype=float)


def _union(a, b):
    """Two window tables of one length as one (training plus validation windows)."""
    from brakedist.data.windows import WindowTable

    return WindowTable(
        np.concatenate([a.session, b.session]), np.concatenate([a.start, b.start]), a.length
    )


def _fresh_config(data: Path, prof: Profile, seed: int, fresh_seed: int | None):
    """The protocol of a fresh set of the data set's car, or None (not simulated by us)."""
    import json

    from brakedist.sim import ProtocolConfig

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


def _fresh_evaluation(ds, data, out, prof, seed, fresh_seed, trackers, peers, console, progress):
    """Score every session-protocol fold model on a large fresh set of the same car."""
    from brakedist.data.windows import build_windows, gather, labels_for
    from brakedist.sim import load_params, simulate_dataset
    from brakedist.train.checkpoint import load_checkpoint, predict

    cfg = _fresh_config(data, prof, seed, fresh_seed)
    if cfg is None:
        console.log("fresh-set evaluation skipped: the data set was not simulated here")
        return None
    fresh_dir = out / "fresh_data"
    if not _simulated_with(fresh_dir, cfg):
        console.log(f"simulating {2 * cfg.sessions_per_surface} fresh sessions into {fresh_dir}")
        simulate_dataset(fresh_dir, cfg, load_params(), progress=progress, force=True)
    fds = load_dataset(fresh_dir)
    ft = build_windows(fds, range(fds.n_sessions), LENGTH, hop=LENGTH)
    xf = gather(fds, ft)
    y = labels_for(fds, ft).astype(float)
    from brakedist.models.registry import model_info

    errs: dict[str, list[np.ndarray]] = {}
    kinds: dict[str, str] = {}
    macs: dict[str, int] = {}
    speed = []

    def add(name, kind, pred):
        errs.setdefault(name, []).append(np.abs(np.asarray(pred, float) - y))
        kinds[name] = kind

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
        for name, pred in references_on(ds, _union(split.train, split.val), fds, ft).items():
            add(name, "reference", pred)
        det = trackers[fold].predict_details(xf)
        add("ordertrack", "ours", det["distance_ft"])
        macs["ordertrack"] = trackers[fold].macs_per_window(LENGTH)["total"]
        speed.append(speed_rmse_mph(fds, ft, det["speed_mps"]))
        if fold in peers and (
            prof.fresh_peer_folds is None or len(errs.get("minirocket", ())) < prof.fresh_peer_folds
        ):
            add("minirocket", "peer", _peer_predict(peers[fold], xf))
        members = []
        for plan in prof.models:
            fold_dir = out / "runs" / plan.name / "session" / f"fold{fold}"
            module, meta = load_checkpoint(fold_dir / "best.ckpt")
            if int(meta.get("length", 0)) != LENGTH:
                continue  # resnet2d reads 10,000-sample windows: not these windows
            pred = predict(module, xf)
            add(plan.name, plan.kind, pred)
            macs[plan.name] = model_info(plan.name).macs
            if plan.kind == "ours":
                members.append(pred)
                for extra in plan.ensemble_seeds:
                    m, _ = load_checkpoint(fold_dir / f"train_seed{extra}" / "best.ckpt")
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


def _simulated_with(data: Path, cfg) -> bool:
    """Whether ``data`` holds a complete data set simulated with exactly this protocol."""
    import json

    recipe = data / "simulation.json"
    if not (data / "data_entry.csv").is_file() or not recipe.is_file():
        return False
    try:
        saved = json.loads(recipe.read_text())["protocol"]
    except (ValueError, KeyError):
        return False
    return saved == json.loads(json.dumps(asdict(cfg), default=list))


def _ensemble(ds: Dataset, out: Path, protocol: str, folds, plans: list[ModelPlan]) -> list[dict]:
    """Average our models' window predictions (same split, same windows) and score them.

    Members: each plan's run with the profile's seed plus its ``ensemble_seeds`` runs.
    """
    import csv

    from brakedist.data.windows import WindowTable

    if not plans:
        return []
    by_file = {e.file: i for i, e in enumerate(ds.entries)}
    scored = []
    for fold in folds:
        preds, keys = [], None
        members = []
        for plan in plans:
            fold_dir = out / "runs" / plan.name / protocol / f"fold{fold}"
            members += [fold_dir, *(fold_dir / f"train_seed{s}" for s in plan.ensemble_seeds)]
        for member in members:
            with open(member / "predictions.csv") as fh:
                rows = list(csv.DictReader(fh))
            k = [(r["file"], int(r["window_start"])) for r in rows]
            if keys is not None and k != keys:
                return []  # different windows (another length): no ensemble
            keys = k
            preds.append([float(r["prediction_ft"]) for r in rows])
        table = WindowTable(
            np.array([by_file[f] for f, _ in keys], dtype=np.int64),
            np.array([s for _, s in keys], dtype=np.int64),
            0,
        )
        scored.append(score(ds, table, np.mean(preds, axis=0)))
    return scored


def _versions() -> dict[str, str]:
    import lightning
    import numpy
    import scipy
    import torch

    import brakedist

    return {
        "python": platform.python_version(),
        "brakedist": brakedist.__version__,
        "torch": torch.__version__,
        "lightning": lightning.__version__,
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "machine": platform.machine(),
        "cpus": str(__import__("os").cpu_count()),
    }


def _row(name: str, kind: str, protocol: str, folds: list[dict], note: str = "") -> dict:
    def stat(key, per_session=False):
        vals = [(f["per_session"] if per_session else f)[key] for f in folds]
        return summarize_folds(vals)

    row = {
        "model": name,
        "kind": kind,
        "protocol": protocol,
        "note": note,
        "paper_ft": PAPER_FT.get(name) if protocol == "paper" else None,
        "paper_note": PAPER_NOTE.get(name) if protocol == "paper" else None,
        "folds": folds,
    }
    for key in ("mae_ft", "rmse_ft", "p95_abs_err_ft"):
        s = stat(key)
        row[f"{key}_mean"], row[f"{key}_std"] = s["mean"], s["std"]
    s = stat("mae_ft", per_session=True)
    row["session_mae_ft_mean"], row["session_mae_ft_std"] = s["mean"], s["std"]
    row["n_folds"] = len(folds)
    for group in ("by_surface", "by_speed_mph"):
        keys = sorted({k for f in folds for k in f[group]})
        row[group] = {
            k: float(np.mean([f[group][k] for f in folds if k in f[group]])) for k in keys
        }
    return row


def reproduce(
    data: str | Path | None = None,
    out: str | Path = "runs/reproduce",
    profile: str = "default",
    *,
    seed: int = 0,
    progress: bool = True,
    report: bool = True,
    fresh_seed: int | None = None,
) -> dict:
    """Run everything and write RUN/results.json, RUN/results.md (and RUN/report.html).

    Args:
        data: a data set; None simulates the profile's default set into RUN/data.
        out: run folder.
        profile: quick, default or paper.
        seed: seed of simulation, splits and training.
        fresh_seed: seed of the fresh sessions (default ``seed + 1000``); the car is the
            data set's.
        progress: progress bars and one line per finished row.
        report: write report.html at the end (when the report module is available).
    """
    from rich.console import Console

    console = Console(stderr=True, quiet=not progress)
    prof = get_profile(profile)
    out = Path(out)
    t0 = time.time()
    timings: dict[str, float] = {}
    if data is None:
        from brakedist.sim import ProtocolConfig, simulate_dataset

        data = out / "data"
        cfg = ProtocolConfig(seed=seed, **prof.sim)
        if not _simulated_with(data, cfg):  # absent, or from another seed or profile
            console.log(f"simulating the default data set into {data}")
            simulate_dataset(data, cfg, progress=progress, force=True)
        timings["simulate_s"] = time.time() - t0
    data = str(data)
    t = time.time()
    ds = load_dataset(data, progress=progress)
    timings["load_s"] = time.time() - t

    t = time.time()
    sweep = run_sweep(
        ds,
        data,
        out / "sweep",
        lengths=prof.sweep_lengths,
        preset=prof.sweep_preset,
        overrides=prof.sweep_overrides,
        seed=seed,
        progress=progress,
    )
    timings["sweep_s"] = time.time() - t
    console.log(f"sweep: chosen length {sweep['chosen_length']} (paper: 6288)")

    from brakedist.data.windows import gather

    rows = []
    trackers: dict[int, object] = {}  # session fold -> fitted order tracker
    peers: dict[int, object] = {}  # session fold -> fitted MiniRocket
    speed_rmse: dict[str, list[float]] = {}
    for protocol, folds in (("paper", prof.paper_folds), ("session", prof.session_folds)):
        refs: dict[str, list[dict]] = {}
        peer: list[dict] = []
        track: list[dict] = []
        t_track = 0.0
        for fold in folds:
            split = split_for(
                ds,
                RunSpec(
                    dataset=data,
                    model="linear",
                    protocol=protocol,
                    fold=fold,
                    length=6288,
                    seed=seed,
                    k=prof.k,
                ),
            )
            for name, pred in reference_predictions(ds, split).items():
                refs.setdefault(name, []).append(score(ds, split.test, pred))
            model = _fit_peer(ds, split, seed)
            if model is not None:
                peer.append(score(ds, split.test, _peer_predict(model, gather(ds, split.test))))
                if protocol == "session":
                    peers[fold] = model
            # The order tracker: no hyperparameter is chosen on validation windows, so it
            # learns from training and validation sessions (never the test sessions).
            t = time.time()
            tracker = fit_ordertrack(ds, _union(split.train, split.val))
            det = tracker.predict_details(gather(ds, split.test))
            tracker.save(out / "runs" / "ordertrack" / protocol / f"fold{fold}" / "model.npz")
            track.append(score(ds, split.test, det["distance_ft"]))
            rm = speed_rmse_mph(ds, split.test, det["speed_mps"])
            if rm is not None:
                speed_rmse.setdefault(protocol, []).append(rm)
            t_track += time.time() - t
            if protocol == "session":
                trackers[fold] = tracker
        for name, folds_m in refs.items():
            rows.append(_row(name, "reference", protocol, folds_m, REFERENCE_NOTE.get(name, "")))
        if peer:
            rows.append(_row("minirocket", "peer", protocol, peer, "aeon MiniRocketRegressor"))
        else:
            console.log("minirocket row skipped: aeon is not installed (pip install aeon)")
        row = _row("ordertrack", "ours", protocol, track, ORDERTRACK_NOTE)
        row["seconds"] = t_track
        row["macs_per_window"] = tracker.macs_per_window(LENGTH)
        if speed_rmse.get(protocol):
            row["speed_rmse_mph"] = float(np.mean(speed_rmse[protocol]))
        rows.append(row)
        console.log(
            f"{protocol:7s} ordertrack    MAE {row['mae_ft_mean']:.2f} "
            f"+- {row['mae_ft_std']:.2f} ft ({t_track:.0f} s)"
        )
        for plan in prof.models:
            t = time.time()
            fold_metrics = []
            for fold in folds:
                spec = RunSpec(
                    dataset=data,
                    model=plan.name,
                    protocol=protocol,
                    fold=fold,
                    preset=plan.preset,
                    seed=seed,
                    k=prof.k,
                    max_train_windows=plan.max_train_windows,
                    overrides=dict(plan.overrides),
                )
                fold_dir = out / "runs" / plan.name / protocol / f"fold{fold}"
                fold_metrics.append(train_run(spec, fold_dir, ds=ds, progress=False))
                for extra in plan.ensemble_seeds:
                    member = replace(spec, overrides={**spec.overrides, "seed": extra})
                    train_run(member, fold_dir / f"train_seed{extra}", ds=ds, progress=False)
            note = (
                f"preset {plan.preset}"
                + (f", {plan.overrides}" if plan.overrides else "")
                + (
                    f", at most {plan.max_train_windows} training windows"
                    if plan.max_train_windows
                    else ""
                )
            )
            row = _row(plan.name, plan.kind, protocol, fold_metrics, note)
            row["seconds"] = time.time() - t
            rows.append(row)
            timings[f"{plan.name}/{protocol}_s"] = row["seconds"]
            console.log(
                f"{protocol:7s} {plan.name:13s} MAE {row['mae_ft_mean']:.2f} "
                f"+- {row['mae_ft_std']:.2f} ft ({row['seconds']:.0f} s)"
            )

        ens = _ensemble(ds, out, protocol, folds, [p for p in prof.models if p.kind == "ours"])
        if ens:
            rows.append(
                _row(
                    "ours_ensemble",
                    "ours",
                    protocol,
                    ens,
                    "mean of our models' predictions per window (every training seed)",
                )
            )

    fresh = None
    if prof.fresh_sessions_per_surface and prof.session_folds:
        t = time.time()
        fresh = _fresh_evaluation(
            ds, data, out, prof, seed, fresh_seed, trackers, peers, console, progress
        )
        timings["fresh_s"] = time.time() - t
    robust = []
    if prof.robust_rows:
        t = time.time()
        chosen = tuple(r for r in ROBUSTNESS if r.name in prof.robust_rows)
        robust = robustness(chosen, prof.sim, *prof.robust_sessions, seed=seed, progress=progress)
        timings["robustness_s"] = time.time() - t

    timings["total_s"] = time.time() - t0
    results = {
        "profile": prof.name,
        "profile_note": prof.note,
        "data": data,
        "dataset": ds.summary(),
        "seed": seed,
        "config": {"profile": asdict(prof)},
        "versions": _versions(),
        "timings": timings,
        "paper": {
            "resnet1d_ft": 3.79,
            "resnet2d_ft": 3.19,
            "linear": "about 1 ft worse than the CNNs",
            "chosen_length": 6288,
        },
        "leak": LEAK_SENTENCE,
        "sweep": sweep,
        "rows": rows,
        "fresh": fresh,
        "robustness": robust,
    }
    results["headline"] = _headline(rows, fresh)
    write_json(out / "results.json", results)
    write_text_atomic(out / "results.md", results_markdown(results))
    if report:
        try:
            from brakedist.report import write_report
        except ImportError:
            write_report = None
        if write_report is not None:
            write_report(out)
    return results


def _headline(rows: list[dict], fresh: dict | None = None) -> dict:
    """Our best session-protocol model against the oracle, and on the fresh sessions."""
    sess = {r["model"]: r for r in rows if r["protocol"] == "session"}
    ours = [r for r in sess.values() if r["kind"] == "ours"]
    if not ours:
        return {}
    best = min(ours, key=lambda r: r["mae_ft_mean"])
    out = {"best_model": best["model"], "best_session_mae_ft": best["mae_ft_mean"]}
    if "oracle" in sess:
        out["oracle_session_mae_ft"] = sess["oracle"]["mae_ft_mean"]
        out["ratio_to_oracle"] = best["mae_ft_mean"] / sess["oracle"]["mae_ft_mean"]
    if fresh:
        by = {r["model"]: r for r in fresh["rows"]}
        own = [r for r in fresh["rows"] if r["kind"] == "ours"]
        fb = min(own, key=lambda r: r["mae_ft"]) if own else None
        if fb is not None:
            out["fresh"] = {
                "best_model": fb["model"],
                "mae_ft": fb["mae_ft"],
                "mae_ci": fb["mae_ci"],
                "ratio_to_oracle": fb["ratio_to_oracle"],
                "ratio_ci": fb["ratio_ci"],
                "nominal_speed_mae_ft": by.get("nominal_speed", {}).get("mae_ft"),
                "oracle_mae_ft": by.get("oracle", {}).get("mae_ft"),
                "n_sessions": fresh["n_sessions"],
            }
    return out


def _fmt(mean: float, std: float, n: int) -> str:
    if not np.isfinite(mean):
        return "-"
    return f"{mean:.2f} ± {std:.2f}" if n > 1 else f"{mean:.2f}"


def results_markdown(results: dict) -> str:
    """The results table as Markdown: the paper's figures beside ours, both protocols.

    Args:
        results: what :func:`reproduce` returns.
    """
    lines = [
        f"# brakedist reproduction ({results['profile']} profile)",
        "",
        f"Data: `{results['data']}` ({results['dataset']['n_sessions']} sessions). "
        f"{results['profile_note']}.",
        "",
        results["leak"],
        "",
        "Test error in ft over folds (mean ± standard deviation); per window unless noted; "
        "the paper reports test L1 per window under its protocol.",
        "",
        "| protocol | model | kind | paper (ft) | MAE (ft) | RMSE (ft) | p95 (ft) | "
        "MAE per session (ft) | folds | note |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results["rows"]:
        paper = f"{r['paper_ft']:.2f}" if r["paper_ft"] else (r["paper_note"] or "")
        n = r["n_folds"]
        lines.append(
            f"| {r['protocol']} | {r['model']} | {r['kind']} | {paper} | "
            f"{_fmt(r['mae_ft_mean'], r['mae_ft_std'], n)} | "
            f"{_fmt(r['rmse_ft_mean'], r['rmse_ft_std'], n)} | "
            f"{_fmt(r['p95_abs_err_ft_mean'], r['p95_abs_err_ft_std'], n)} | "
            f"{_fmt(r['session_mae_ft_mean'], r['session_mae_ft_std'], n)} | {n} | "
            f"{r['note']} |"
        )
    sw = results["sweep"]
    lines += [
        "",
        f"Length sweep (linear baseline): chosen length {sw['chosen_length']} on the "
        f"paper protocol, {sw['chosen_by_protocol'].get('session')} on the session "
        "protocol (paper: 6288).",
        "",
    ]
    h = results.get("headline") or {}
    if "ratio_to_oracle" in h:
        lines.append(
            f"Best of ours on the session protocol: {h['best_model']} at "
            f"{h['best_session_mae_ft']:.2f} ft, {h['ratio_to_oracle']:.2f}x the oracle's "
            f"{h['oracle_session_mae_ft']:.2f} ft."
        )
    lines += _fresh_markdown(results.get("fresh"), results["rows"])
    lines += _robust_markdown(results.get("robustness") or [])
    t = results["timings"]
    lines += ["", f"Total time {t['total_s'] / 60:.1f} min.", ""]
    return "\n".join(lines)


def _ci(v, ci) -> str:
    if v is None:
        return "-"
    return f"{v:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"


def _fresh_markdown(fresh: dict | None, rows: list[dict]) -> list[str]:
    """The fresh-sessions table and the speed estimate's error."""
    lines = ["", "## Fresh sessions of the same car", ""]
    if not fresh:
        return lines + ["Not run: the data set was not simulated here (no simulation.json).", ""]
    lines += [
        f"Data: `{fresh['data']}` ({fresh['n_sessions']} sessions, {fresh['n_windows']} "
        f"windows of {fresh['length']} samples; seed {fresh['seed']}, car seed "
        f"{fresh['car_seed']}). {fresh['note'][0].upper() + fresh['note'][1:]}. The training "
        "data set is where choices were made; this one only reports.",
        "",
        "| model | kind | MAE (ft) [95 % CI] | ratio to oracle [95 % CI] | speed RMSE (mph) | "
        "mult-adds a window | fold models |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in sorted(fresh["rows"], key=lambda r: r["mae_ft"]):
        sp = f"{r['speed_rmse_mph']:.2f}" if r.get("speed_rmse_mph") is not None else ""
        m = r.get("macs_per_window")
        lines.append(
            f"| {r['model']} | {r['kind']} | {_ci(r['mae_ft'], r['mae_ci'])} | "
            f"{_ci(r['ratio_to_oracle'], r['ratio_ci'])} | {sp} | "
            f"{'' if m is None else (f'{m / 1e6:.1f} M' if m >= 1e5 else f'{m / 1e3:.1f} k')} | "
            f"{r.get('n_fold_models', '')} |"
        )
    lines += [
        "",
        "Speed estimate of `ordertrack` against truth.csv (RMSE over windows, mean over folds):",
        "",
    ]
    for r in rows:
        if r["model"] == "ordertrack" and r.get("speed_rmse_mph") is not None:
            lines.append(f"- {r['protocol']} protocol test windows: {r['speed_rmse_mph']:.2f} mph")
    for r in fresh["rows"]:
        if r.get("speed_rmse_mph") is not None:
            lines.append(f"- fresh sessions: {r['speed_rmse_mph']:.2f} mph")
    lines.append(
        "- the nominal speed itself is uniform within +-2 mph of the truth (RMSE 1.15 mph)"
    )
    n_folds = len(fresh["folds"])
    if any(r.get("n_fold_models", n_folds) < n_folds for r in fresh["rows"]):
        lines.append(
            f"- a row scored by fewer than the {n_folds} fold models is the mean of the first "
            "ones (MiniRocket's transform is the costliest step of the fresh evaluation)"
        )
    lines.append(
        "- mult-adds: products as the registry counts them for the CNNs (no FFT); "
        "`ordertrack`'s figure includes its FFTs (n log2 n per axis)"
    )
    return lines + [""]


def _robust_markdown(robust: list[dict]) -> list[str]:
    """The robustness table: the order tracker under changed physics."""
    lines = ["## Where it breaks", ""]
    if not robust:
        return lines + ["Not run in this profile.", ""]
    n = robust[0]
    lines += [
        f"`ordertrack` trained on {n['n_train_sessions']} and tested on "
        f"{n['n_test_sessions']} simulated sessions per row (small sets: read the ratios, not "
        "the second decimal). A row marked test-only trains on the default physics. "
        "'fell back': the share of windows whose surface's fine speed lost to the coarse "
        "band-level speed on the training sessions, so the coarse speed was used and flagged.",
        "",
        "| perturbation | test only | ordertrack (ft) | nominal table (ft) | oracle (ft) | "
        "ratio to oracle | ratio to table | speed RMSE (mph) | surface accuracy | fell back |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in robust:
        m = r["mae_ft"]
        sp = "-" if r["speed_rmse_mph"] is None else f"{r['speed_rmse_mph']:.2f}"
        lines.append(
            f"| {r['name']} | {'yes' if r['test_only'] else ''} | {m['ordertrack']:.2f} | "
            f"{m['nominal_speed']:.2f} | {m['oracle']:.2f} | {r['ratio_to_oracle']:.2f} | "
            f"{r['ratio_to_nominal']:.2f} | {sp} | {r['surface_accuracy']:.2f} | "
            f"{r['fallback_fraction']:.0%} |"
        )
    return lines + [""]
