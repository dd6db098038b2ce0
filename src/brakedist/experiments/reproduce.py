"""The full reproduction: data, sweep, reference rows, the paper's models and ours,
both protocols, fresh sessions, intervals, robustness, one results table.

It runs as stages (:func:`stage_list`), each a function from the results of the stages it
needs to a typed result of its own, written under ``RUN/stages`` when it finishes
(:mod:`brakedist.experiments.stages`): ``data``, ``sweep``, then per protocol
``references/PROTOCOL`` (the references, MiniRocket, the order tracker), per model one stage
per training fold ``MODEL/PROTOCOL/foldK`` and its row ``MODEL/PROTOCOL``, and
``ensemble/PROTOCOL``; then ``fresh``, ``intervals``,
``robustness`` and ``report``. ``resume=True`` reads a finished stage back instead of
running it; ``stages=[...]`` runs a named subset.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import lightning
import numpy as np
import scipy
import torch
from rich.console import Console

import brakedist
from brakedist.data.layout import PAPER_LENGTH
from brakedist.errors import InputError
from brakedist.experiments.fresh import FoldModels, FreshRequest, fresh_evaluation, simulated_with
from brakedist.experiments.fresh_intervals import interval_stage
from brakedist.experiments.profiles import ModelPlan, Profile, get_profile, training_scale
from brakedist.experiments.robust import ROBUSTNESS, robustness
from brakedist.experiments.rows import (
    ensemble_rows,
    model_fold,
    model_rows,
    reference_rows,
)
from brakedist.experiments.stages import (
    PROTOCOLS,
    Context,
    DataResult,
    FoldResult,
    FreshResult,
    IntervalsResult,
    Oof,
    ReportResult,
    RobustnessResult,
    RowsResult,
    Stage,
    SweepResult,
    run_stages,
)
from brakedist.experiments.summary import (
    LEAK_SENTENCE,
    PAPER_FT,
    PAPER_NOTE,
    TRACKERS,
    headline_of,
    results_markdown,
)
from brakedist.experiments.sweep import run_sweep
from brakedist.io import write_text_atomic
from brakedist.results import Fresh, Intervals, Results, RobustResult, from_plain, plain
from brakedist.sim import ProtocolConfig, simulate_dataset


def data_stage(ctx: Context, done: dict[str, Any]) -> DataResult:
    """The data set: the given one, or the profile's simulated into RUN/data."""
    t0 = time.time()
    timings: dict[str, float] = {}
    data = ctx.data
    if data is None:
        data = ctx.folder.data
        cfg = ProtocolConfig(seed=ctx.seed, **{**ctx.prof.sim, "speed_channel": ctx.speed_channel})
        if not simulated_with(data, cfg):  # absent, or from another seed or profile
            ctx.console.log(f"simulating the default data set into {data}")
            simulate_dataset(data, cfg, progress=ctx.progress, force=True)
        timings["simulate_s"] = time.time() - t0
    t = time.time()
    result = DataResult(str(data), {}, timings)
    ctx._ds = None
    result.dataset = ctx.dataset(result).summary()
    timings["load_s"] = time.time() - t
    return result


def sweep_stage(ctx: Context, done: dict[str, Any]) -> SweepResult:
    """The linear baseline at each length; the length of lowest validation MAE."""
    t = time.time()
    data = done["data"]
    sweep = run_sweep(
        ctx.dataset(data),
        data.data,
        ctx.folder.sweep,
        lengths=ctx.prof.sweep_lengths,
        preset=ctx.prof.sweep_preset,
        overrides={**ctx.prof.sweep_overrides, **ctx.scale},
        seed=ctx.seed,
        progress=ctx.progress,
        resume=ctx.resume,
    )
    ctx.console.log(f"sweep: chosen length {sweep['chosen_length']} (paper: {PAPER_LENGTH})")
    return SweepResult(sweep, time.time() - t)


def _rows_stage(protocol: str) -> Callable[[Context, dict[str, Any]], RowsResult]:
    def run(ctx: Context, done: dict[str, Any]) -> RowsResult:
        return reference_rows(ctx, done["data"], protocol)

    return run


def _fold_stage(
    plan: ModelPlan, protocol: str, fold: int
) -> Callable[[Context, dict[str, Any]], FoldResult]:
    def run(ctx: Context, done: dict[str, Any]) -> FoldResult:
        return model_fold(ctx, done["data"], plan, protocol, fold)

    return run


def _model_stage(plan: ModelPlan, protocol: str) -> Callable[[Context, dict[str, Any]], RowsResult]:
    def run(ctx: Context, done: dict[str, Any]) -> RowsResult:
        return model_rows(
            ctx, plan, protocol, [r for r in done.values() if isinstance(r, FoldResult)]
        )

    return run


def _model_stages(plan: ModelPlan, protocol: str, folds: Sequence[int]) -> list[Stage]:
    """One stage per training fold (each resumable on its own), then the row from them."""
    name = f"{plan.name}/{protocol}"
    stages = [
        Stage(f"{name}/fold{f}", ("data",), _fold_stage(plan, protocol, f), FoldResult)
        for f in folds
    ]
    row_needs = tuple(s.name for s in stages)
    return [*stages, Stage(name, row_needs, _model_stage(plan, protocol), RowsResult)]


def _ensemble_stage(protocol: str) -> Callable[[Context, dict[str, Any]], RowsResult]:
    def run(ctx: Context, done: dict[str, Any]) -> RowsResult:
        return ensemble_rows(ctx, done["data"], protocol)

    return run


def fresh_stage(ctx: Context, done: dict[str, Any]) -> FreshResult:
    """Every session fold's models on a large fresh set of the same car."""
    t = time.time()
    data = done["data"]
    folds = ctx.prof.session_folds
    req = FreshRequest(
        ctx.dataset(data), data.data, ctx.out, ctx.prof, ctx.seed, ctx.fresh_seed, ctx.progress
    )
    cap = ctx.prof.fresh_peer_folds  # the fresh set scores this many folds' MiniRocket
    models = FoldModels(
        {name: {f: ctx.tracker("session", f, name) for f in folds} for name in TRACKERS},
        {f: p for f in folds[:cap] if (p := ctx.peer(data, f)) is not None},
    )
    section, preds = fresh_evaluation(req, models, ctx.console)
    fresh = None if section is None else from_plain(Fresh, plain(section), "fresh")
    return FreshResult(fresh, time.time() - t, preds)


def session_rows(done: dict[str, Any]) -> list[RowsResult]:
    """The session protocol's row stages, in the table's order."""
    return [r for name, r in done.items() if name.endswith("/session")]


def intervals_stage(ctx: Context, done: dict[str, Any]) -> IntervalsResult:
    """Calibrated on the out-of-fold predictions, measured on the fresh sessions."""
    t = time.time()
    oof: Oof = {}
    rows: list[dict] = []
    for part in session_rows(done):
        oof.update(part.oof)
        rows += [dataclasses.asdict(r) for r in part.rows]
    fresh = done["fresh"].predictions
    kinds = {r["model"]: r["kind"] for r in rows}
    best = headline_of(rows).get("best_model")
    ds = ctx.dataset(done["data"])
    got = interval_stage(
        ds, oof, fresh.as_dict() if fresh else None, kinds, ctx.prof.session_folds, ctx.out, best
    )
    ivl = None if got is None else from_plain(Intervals, plain(got), "intervals")
    return IntervalsResult(ivl, time.time() - t)


def robustness_stage(ctx: Context, done: dict[str, Any]) -> RobustnessResult:
    """The order tracker under changed physics beside its references."""
    t = time.time()
    chosen = tuple(r for r in ROBUSTNESS if r.name in ctx.prof.robust_rows)
    got = robustness(
        chosen, ctx.prof.sim, *ctx.prof.robust_sessions, seed=ctx.seed, progress=ctx.progress
    )
    rows = [from_plain(RobustResult, plain(r), "robustness") for r in got]
    return RobustnessResult(rows, time.time() - t)


def report_stage(ctx: Context, done: dict[str, Any]) -> ReportResult:
    """results.json, results.md and report.html from every stage's result."""
    t = time.time()
    ctx.results = write_results(ctx, done)
    return ReportResult(time.time() - t)


def stage_list(prof: Profile) -> list[Stage]:
    """The stages of a profile, in the order they run."""
    stages = [
        Stage("data", (), data_stage, DataResult),
        Stage("sweep", ("data",), sweep_stage, SweepResult),
    ]
    for protocol in PROTOCOLS:
        stages.append(Stage(f"references/{protocol}", ("data",), _rows_stage(protocol), RowsResult))
        folds = prof.paper_folds if protocol == "paper" else prof.session_folds
        plans = [p for p in prof.models if protocol in p.protocols]
        for plan in plans:
            stages += _model_stages(plan, protocol, folds)
        ours = tuple(f"{p.name}/{protocol}" for p in plans if p.kind == "ours")
        stages.append(
            Stage(f"ensemble/{protocol}", ("data", *ours), _ensemble_stage(protocol), RowsResult)
        )
    rows = tuple(s.name for s in stages[2:] if s.result is RowsResult)
    session = tuple(n for n in rows if n.endswith("/session"))
    if prof.fresh_sessions_per_surface and prof.session_folds:
        models = tuple(f"{p.name}/session" for p in prof.models if "session" in p.protocols)
        stages.append(
            Stage("fresh", ("data", "references/session", *models), fresh_stage, FreshResult)
        )
        stages.append(
            Stage("intervals", ("data", *session, "fresh"), intervals_stage, IntervalsResult)
        )
    if prof.robust_rows:
        stages.append(Stage("robustness", (), robustness_stage, RobustnessResult))
    before = tuple(s.name for s in stages)
    stages.append(Stage("report", before, report_stage, ReportResult))
    return stages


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


def _timings(done: dict[str, Any]) -> dict[str, float]:
    """Seconds by stage, under the names results.json has always used."""
    timings = dict(done["data"].timings)
    timings["sweep_s"] = done["sweep"].seconds
    train_s = float(done["sweep"].sweep.get("train_s", 0.0))
    reused = int(done["sweep"].sweep.get("reused", 0))
    for name, got in done.items():
        if isinstance(got, RowsResult):
            train_s, reused = train_s + got.train_s, reused + got.reused
            model, protocol = name.split("/")
            if model not in ("references", "ensemble"):
                timings[f"{model}/{protocol}_s"] = got.seconds
    for name in ("fresh", "intervals", "robustness"):
        if name in done:
            timings[f"{name}_s"] = done[name].seconds
    timings["train_s"] = train_s
    timings["reused_runs"] = float(reused)
    return timings


def write_results(ctx: Context, done: dict[str, Any]) -> Results:
    """results.json and results.md from the stages' results (and report.html)."""
    data: DataResult = done["data"]
    rows = [
        dataclasses.asdict(r)
        for got in done.values()
        if isinstance(got, RowsResult)
        for r in got.rows
    ]
    fresh = done["fresh"].fresh if "fresh" in done else None
    fresh = None if fresh is None else dataclasses.asdict(fresh)
    ivl = done["intervals"].intervals if "intervals" in done else None
    robust = done["robustness"].robustness if "robustness" in done else []
    timings = _timings(done)
    timings["total_s"] = time.time() - ctx.t0
    results = {
        "profile": ctx.prof.name,
        "profile_note": ctx.prof.note,
        "data": data.data,
        "dataset": data.dataset,
        "seed": ctx.seed,
        "config": {"profile": dataclasses.asdict(ctx.prof)},
        "versions": _versions(),
        "timings": timings,
        "paper": {
            "resnet1d_ft": PAPER_FT["resnet1d"],
            "resnet2d_ft": PAPER_FT["resnet2d"],
            "linear": PAPER_NOTE["linear"],
            "chosen_length": PAPER_LENGTH,
        },
        "leak": LEAK_SENTENCE,
        "sweep": done["sweep"].sweep,
        "rows": rows,
        "fresh": fresh,
        "robustness": [dataclasses.asdict(r) for r in robust],
        "intervals": None if ivl is None else dataclasses.asdict(ivl),
    }
    results["headline"] = headline_of(rows, fresh)
    typed = Results.from_dict(plain(results))  # the one schema checks what is written
    typed.save(ctx.folder.results_json)
    write_text_atomic(ctx.folder.results_md, results_markdown(typed.to_dict()))
    if ctx.report:
        try:
            # The report imports matplotlib: only when the page is written.
            from brakedist.report import write_report
        except ImportError:
            write_report = None
        if write_report is not None:
            write_report(ctx.out)
    return typed


def reproduce(  # noqa: PLR0913 - the Python API of `brakedist reproduce`: one per option
    data: str | Path | None = None,
    out: str | Path = "runs/reproduce",
    profile: str | Profile = "default",
    *,
    seed: int = 0,
    progress: bool = True,
    report: bool = True,
    fresh_seed: int | None = None,
    devices: int = 1,
    speed_channel: bool = False,
    resume: bool = False,
    stages: Sequence[str] | None = None,
) -> Results | None:
    """Run every stage (or those named) and write RUN/results.json, RUN/results.md (and
    RUN/report.html).

    Args:
        data: a data set; None simulates the profile's default set into RUN/data.
        out: run folder.
        profile: quick, default or paper, or a :class:`Profile` (one of them changed, say
            with fewer fresh sessions: ``dataclasses.replace``).
        seed: seed of simulation, splits and training.
        fresh_seed: seed of the fresh sessions (default ``seed + 1000``); the car is the
            data set's.
        progress: progress bars and one line per finished row.
        report: write report.html at the end (when the report module is available).
        devices: data-parallel processes for every training it runs (the sweep's and the
            models'), as ``brakedist train --devices``: the batch stays global; each
            training spawns them (:func:`~brakedist.experiments.profiles.training_scale`).
        speed_channel: simulate the default set (and so its fresh set) with a CAN speed
            channel (``simulate --speed-channel``): the tables gain ``measured_speed`` and
            ``ordertrack+speed``. Only where ``data`` is None.
        resume: read back every stage already finished in ``out`` under the same settings
            instead of running it, reuse the training runs already there with the same
            spec, settings and data digest, and continue interrupted ones from their last
            checkpoint (a long profile survives a stop). ``timings`` gains ``train_s``
            (every run's own training seconds, reused ones included) and ``reused_runs``.
        stages: run only these stages (:func:`stage_list`'s names); every stage they need
            must be finished in ``out``. None: every stage.

    Returns:
        The results, or None where ``stages`` leaves out ``report``.

    Raises:
        InputError: ``devices`` below 1, started by torchrun or srun, an unknown stage, or
            a named stage whose inputs are not finished (before anything is simulated or
            trained).
    """
    scale = training_scale(devices)  # checked before anything is simulated or trained
    if speed_channel and data is not None:
        raise InputError(
            "--speed-channel simulates the default set with a speed channel; a given data "
            "set brings its own (data_entry.csv's measured_speed_mph)"
        )
    ctx = Context(
        out=Path(out),
        prof=profile if isinstance(profile, Profile) else get_profile(profile),
        seed=seed,
        fresh_seed=fresh_seed,
        data=None if data is None else Path(data),
        speed_channel=speed_channel,
        scale=scale,
        resume=resume,
        progress=progress,
        report=report,
        console=Console(stderr=True, quiet=not progress),
    )
    run_stages(ctx, stage_list(ctx.prof), stages)
    if stages and "report" not in stages:
        return None  # a subset: results.json is the report stage's, when it runs
    return ctx.results or Results.load(ctx.folder.results_json)
