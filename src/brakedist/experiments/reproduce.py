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

from brakedist.data.layout import Dataset, load_dataset
from brakedist.errors import InputError
from brakedist.evaluate import summarize_folds
from brakedist.experiments.runs import (
    RunSpec,
    reference_predictions,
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


def _profiles() -> dict[str, Profile]:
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
                *ours,
            ),
            note="CPU budget (~20 min on 2 cores): the paper's CNNs get a few epochs on a "
            "subset of windows, so their rows are under-trained; ours train fully",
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


def _peer_predictions(ds: Dataset, split, seed: int) -> np.ndarray | None:
    """aeon's MiniRocketRegressor on the same windows, when the peers extra is installed."""
    try:
        from aeon.regression.convolution_based import MiniRocketRegressor
    except ImportError:
        return None
    from brakedist.data.windows import gather, labels_for

    model = MiniRocketRegressor(random_state=seed)
    model.fit(gather(ds, split.train).astype(np.float64), labels_for(ds, split.train))
    return np.asarray(model.predict(gather(ds, split.test).astype(np.float64)), dtype=float)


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
) -> dict:
    """Run everything and write RUN/results.json, RUN/results.md (and RUN/report.html).

    Args:
        data: a data set; None simulates the profile's default set into RUN/data.
        out: run folder.
        profile: quick, default or paper.
        seed: seed of simulation, splits and training.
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

    rows = []
    for protocol, folds in (("paper", prof.paper_folds), ("session", prof.session_folds)):
        refs: dict[str, list[dict]] = {}
        peer: list[dict] = []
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
            p = _peer_predictions(ds, split, seed)
            if p is not None:
                peer.append(score(ds, split.test, p))
        for name, folds_m in refs.items():
            rows.append(_row(name, "reference", protocol, folds_m, REFERENCE_NOTE.get(name, "")))
        if peer:
            rows.append(_row("minirocket", "peer", protocol, peer, "aeon MiniRocketRegressor"))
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
    }
    results["headline"] = _headline(rows)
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


def _headline(rows: list[dict]) -> dict:
    """Our best session-protocol model against the oracle."""
    sess = {r["model"]: r for r in rows if r["protocol"] == "session"}
    ours = [r for r in sess.values() if r["kind"] == "ours"]
    if not ours:
        return {}
    best = min(ours, key=lambda r: r["mae_ft_mean"])
    out = {"best_model": best["model"], "best_session_mae_ft": best["mae_ft_mean"]}
    if "oracle" in sess:
        out["oracle_session_mae_ft"] = sess["oracle"]["mae_ft_mean"]
        out["ratio_to_oracle"] = best["mae_ft_mean"] / sess["oracle"]["mae_ft_mean"]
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
    t = results["timings"]
    lines += ["", f"Total time {t['total_s'] / 60:.1f} min.", ""]
    return "\n".join(lines)
