"""The full reproduction: data, sweep, reference rows, the paper's models and ours,
both protocols, one results table.
"""

from __future__ import annotations

import csv
import os
import platform
import time
from dataclasses import asdict, replace
from pathlib import Path

import lightning
import numpy as np
import scipy
import torch
from rich.console import Console

import brakedist
from brakedist.data.contract import PAPER_LENGTH
from brakedist.data.dataset import Dataset, load_dataset
from brakedist.data.windows import WindowTable, gather, union_tables
from brakedist.errors import InputError
from brakedist.experiments.fresh import (
    LENGTH,
    fresh_evaluation,
    fusion_predict,
    simulated_with,
    speed_rmse_mph,
)
from brakedist.experiments.intervals import interval_stage, read_oof
from brakedist.experiments.peer import fit_peer, peer_predict
from brakedist.experiments.profiles import ModelPlan, get_profile
from brakedist.experiments.results import (
    FUSION_NOTE,
    LEAK_SENTENCE,
    ORDERTRACK_NOTE,
    PAPER_FT,
    PAPER_NOTE,
    REFERENCE_NOTE,
    headline_of,
    model_row,
    results_markdown,
)
from brakedist.experiments.robust import ROBUSTNESS, robustness
from brakedist.experiments.runs import train_run
from brakedist.experiments.scoring import reference_predictions, score
from brakedist.experiments.sweep import run_sweep
from brakedist.io import write_text_atomic
from brakedist.models.contract import fit_windows
from brakedist.results import Results, plain
from brakedist.runfolder import ReproductionFolder, RunSpec, split_for
from brakedist.sim import ProtocolConfig, simulate_dataset


def _ensemble(
    ds: Dataset, out: Path, protocol: str, folds, plans: list[ModelPlan], oof: dict | None = None
) -> list[dict]:
    """Average our models' window predictions (same split, same windows) and score them.

    Members: each plan's run with the profile's seed plus its ``ensemble_seeds`` runs.
    ``oof``, a dict, receives each fold's ``(sessions, mean predictions)``.
    """
    if not plans:
        return []
    by_file = {e.file: i for i, e in enumerate(ds.entries)}
    scored = []
    for fold in folds:
        preds, keys = [], None
        members = []
        for plan in plans:
            fold_dir = ReproductionFolder(out).run(plan.name, protocol, fold)
            members += [fold_dir, *(fold_dir.seed_member(s) for s in plan.ensemble_seeds)]
        for member in members:
            with open(member.predictions_csv) as fh:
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
        if oof is not None:
            oof[fold] = (table.session, np.mean(preds, axis=0))
    return scored


def _versions() -> dict[str, str]:
    return {
        "python": platform.python_version(),
        "brakedist": brakedist.__version__,
        "torch": torch.__version__,
        "lightning": lightning.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "machine": platform.machine(),
        "cpus": str(os.cpu_count()),
    }


def reproduce(
    data: str | Path | None = None,
    out: str | Path = "runs/reproduce",
    profile: str = "default",
    *,
    seed: int = 0,
    progress: bool = True,
    report: bool = True,
    fresh_seed: int | None = None,
    devices: int = 1,
    speed_channel: bool = False,
    resume: bool = False,
) -> Results:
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
        devices: data-parallel processes for every training it runs (the sweep's and the
            models'), as ``brakedist train --devices``: the batch stays global.
        speed_channel: simulate the default set (and so its fresh set) with a CAN speed
            channel (``simulate --speed-channel``): the tables gain ``measured_speed`` and
            ``ordertrack+speed``. Only where ``data`` is None.
        resume: reuse every training run already in ``out`` with the same spec,
            settings and data digest, and continue interrupted ones from their last
            checkpoint (a long profile survives a stop); the reference rows, the tracker,
            the fresh and robustness stages are computed again. ``timings`` gains
            ``train_s`` (every run's own training seconds, reused ones included) and
            ``reused_runs``.

    Raises:
        InputError: ``devices`` below 1 (before anything is simulated or trained).
    """
    if devices < 1:
        raise InputError(f"--devices must be >= 1, got {devices}")
    if speed_channel and data is not None:
        raise InputError(
            "--speed-channel simulates the default set with a speed channel; a given data "
            "set brings its own (data_entry.csv's measured_speed_mph)"
        )
    # As `train --devices`: only a value other than 1 goes into the runs' overrides, so a
    # run.json is as before otherwise.
    scale = {} if devices == 1 else {"devices": int(devices)}
    console = Console(stderr=True, quiet=not progress)
    prof = get_profile(profile)
    out = Path(out)
    t0 = time.time()
    timings: dict[str, float] = {}
    if data is None:
        data = ReproductionFolder(out).data
        cfg = ProtocolConfig(seed=seed, **{**prof.sim, "speed_channel": speed_channel})
        if not simulated_with(data, cfg):  # absent, or from another seed or profile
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
        ReproductionFolder(out).sweep,
        lengths=prof.sweep_lengths,
        preset=prof.sweep_preset,
        overrides={**prof.sweep_overrides, **scale},
        seed=seed,
        progress=progress,
        resume=resume,
    )
    timings["sweep_s"] = time.time() - t
    train_s, reused = float(sweep.get("train_s", 0.0)), int(sweep.get("reused", 0))

    def trained(spec: RunSpec, path: Path) -> dict:
        """``train_run`` (reusing a finished run under --resume), its seconds counted."""
        nonlocal train_s, reused
        m = train_run(spec, path, ds=ds, progress=False, reuse=resume)
        train_s += float(m.get("train_seconds", 0.0))
        reused += bool(m.pop("reused", False))
        return m

    console.log(f"sweep: chosen length {sweep['chosen_length']} (paper: {PAPER_LENGTH})")

    rows = []
    trackers: dict[int, object] = {}  # session fold -> fitted order tracker
    peers: dict[int, object] = {}  # session fold -> fitted MiniRocket
    speed_rmse: dict[str, list[float]] = {}
    # Session protocol, model -> fold -> (test sessions, predictions): the out-of-fold
    # predictions the intervals are calibrated on.
    oof: dict[str, dict[int, tuple]] = {}

    def keep_oof(protocol, name, fold, got):
        if protocol == "session" and got is not None:
            oof.setdefault(name, {})[fold] = got

    for protocol, folds in (("paper", prof.paper_folds), ("session", prof.session_folds)):
        refs: dict[str, list[dict]] = {}
        peer: list[dict] = []
        track: list[dict] = []
        fused: list[dict] = []  # ordertrack+speed, where the data set has a speed channel
        t_track = 0.0
        for fold in folds:
            split = split_for(
                ds,
                RunSpec(
                    dataset=data,
                    model="linear",
                    protocol=protocol,
                    fold=fold,
                    length=PAPER_LENGTH,
                    seed=seed,
                    k=prof.k,
                ),
            )
            for name, pred in reference_predictions(ds, split).items():
                refs.setdefault(name, []).append(score(ds, split.test, pred))
                keep_oof(protocol, name, fold, (split.test.session, pred))
            model = fit_peer(ds, split, seed)
            if model is not None:
                pp = peer_predict(model, gather(ds, split.test))
                peer.append(score(ds, split.test, pp))
                keep_oof(protocol, "minirocket", fold, (split.test.session, pp))
                if protocol == "session":
                    peers[fold] = model
            # The order tracker: no hyperparameter is chosen on validation windows, so it
            # learns from training and validation sessions (never the test sessions).
            t = time.time()
            tracker = fit_windows("ordertrack", ds, union_tables(split.train, split.val))
            det = tracker.predict_details(gather(ds, split.test))
            tracker.save(ReproductionFolder(out).run("ordertrack", protocol, fold).ordertrack_npz)
            track.append(score(ds, split.test, det["distance_ft"]))
            keep_oof(protocol, "ordertrack", fold, (split.test.session, det["distance_ft"]))
            fp = fusion_predict(tracker, ds, split.test, det)
            if fp is not None:
                fused.append(score(ds, split.test, fp))
                keep_oof(protocol, "ordertrack+speed", fold, (split.test.session, fp))
            rm = speed_rmse_mph(ds, split.test, det["speed_mps"])
            if rm is not None:
                speed_rmse.setdefault(protocol, []).append(rm)
            t_track += time.time() - t
            if protocol == "session":
                trackers[fold] = tracker
        for name, folds_m in refs.items():
            note = REFERENCE_NOTE.get(name, "")
            rows.append(model_row(name, "reference", protocol, folds_m, note))
        if peer:
            rows.append(model_row("minirocket", "peer", protocol, peer, "aeon MiniRocketRegressor"))
        else:
            console.log("minirocket row skipped: aeon is not installed (pip install aeon)")
        row = model_row("ordertrack", "ours", protocol, track, ORDERTRACK_NOTE)
        row["seconds"] = t_track
        row["macs_per_window"] = tracker.macs_per_window(LENGTH)
        if speed_rmse.get(protocol):
            row["speed_rmse_mph"] = float(np.mean(speed_rmse[protocol]))
        rows.append(row)
        console.log(
            f"{protocol:7s} ordertrack    MAE {row['mae_ft_mean']:.2f} "
            f"+- {row['mae_ft_std']:.2f} ft ({t_track:.0f} s)"
        )
        if len(fused) == len(folds):
            rows.append(model_row("ordertrack+speed", "fusion", protocol, fused, FUSION_NOTE))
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
                    overrides={**plan.overrides, **scale},
                )
                fold_dir = ReproductionFolder(out).run(plan.name, protocol, fold)
                fold_metrics.append(trained(spec, fold_dir.path))
                keep_oof(protocol, plan.name, fold, read_oof(ds, fold_dir.predictions_csv))
                for extra in plan.ensemble_seeds:
                    member = replace(spec, overrides={**spec.overrides, "seed": extra})
                    trained(member, fold_dir.seed_member(extra).path)
            note = (
                f"preset {plan.preset}"
                + (f", {plan.overrides}" if plan.overrides else "")
                + (
                    f", at most {plan.max_train_windows} training windows"
                    if plan.max_train_windows
                    else ""
                )
            )
            row = model_row(plan.name, plan.kind, protocol, fold_metrics, note)
            row["seconds"] = time.time() - t
            rows.append(row)
            timings[f"{plan.name}/{protocol}_s"] = row["seconds"]
            console.log(
                f"{protocol:7s} {plan.name:13s} MAE {row['mae_ft_mean']:.2f} "
                f"+- {row['mae_ft_std']:.2f} ft ({row['seconds']:.0f} s)"
            )

        ours = [p for p in prof.models if p.kind == "ours"]
        ens_oof: dict[int, tuple] = {}
        ens = _ensemble(ds, out, protocol, folds, ours, ens_oof)
        if ens and protocol == "session":
            oof["ours_ensemble"] = ens_oof
        if ens:
            rows.append(
                model_row(
                    "ours_ensemble",
                    "ours",
                    protocol,
                    ens,
                    "mean of our models' predictions per window (every training seed)",
                )
            )

    fresh = intervals = None
    if prof.fresh_sessions_per_surface and prof.session_folds:
        t = time.time()
        keep: dict = {}
        fresh = fresh_evaluation(
            ds, data, out, prof, seed, fresh_seed, trackers, peers, console, progress, keep
        )
        timings["fresh_s"] = time.time() - t
        # Calibrated on the out-of-fold predictions, measured on the fresh sessions.
        t = time.time()
        kinds = {r["model"]: r["kind"] for r in rows if r["protocol"] == "session"}
        best = headline_of(rows).get("best_model")
        intervals = interval_stage(ds, oof, keep, kinds, prof.session_folds, out, best)
        timings["intervals_s"] = time.time() - t
    robust = []
    if prof.robust_rows:
        t = time.time()
        chosen = tuple(r for r in ROBUSTNESS if r.name in prof.robust_rows)
        robust = robustness(chosen, prof.sim, *prof.robust_sessions, seed=seed, progress=progress)
        timings["robustness_s"] = time.time() - t

    timings["train_s"] = train_s
    timings["reused_runs"] = float(reused)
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
            "resnet1d_ft": PAPER_FT["resnet1d"],
            "resnet2d_ft": PAPER_FT["resnet2d"],
            "linear": PAPER_NOTE["linear"],
            "chosen_length": PAPER_LENGTH,
        },
        "leak": LEAK_SENTENCE,
        "sweep": sweep,
        "rows": rows,
        "fresh": fresh,
        "robustness": robust,
        "intervals": intervals,
    }
    results["headline"] = headline_of(rows, fresh)
    typed = Results.from_dict(plain(results))  # the one schema checks what is written
    typed.save(ReproductionFolder(out).results_json)
    write_text_atomic(ReproductionFolder(out).results_md, results_markdown(typed.to_dict()))
    if report:
        try:
            # The report imports matplotlib: only when the page is written.
            from brakedist.report import write_report
        except ImportError:
            write_report = None
        if write_report is not None:
            write_report(out)
    return typed
