"""The physics-grounded session simulator (the embedded default data set).

``simulate_dataset`` writes the paper's layout (data_entry.csv, brake_data_csv/,
truth.csv); see :mod:`brakedist.sim.protocol` for how one session is built and
:mod:`brakedist.sim.params` for every parameter with its unit and source.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path

from brakedist.data.contract import SessionEntry, TruthRow
from brakedist.data.writer import write_dataset
from brakedist.errors import InputError
from brakedist.io import write_text_atomic
from brakedist.sim.params import SimParams, load_params
from brakedist.sim.protocol import (
    ProtocolConfig,
    SessionPlan,
    SimSession,
    make_vehicle,
    plan_sessions,
    session_counts,
    simulate_session,
)

__all__ = [
    "ProtocolConfig",
    "SessionPlan",
    "SimParams",
    "SimSession",
    "load_params",
    "plan_sessions",
    "session_counts",
    "simulate_dataset",
    "simulate_session",
]


def _one(args: tuple[SessionPlan, ProtocolConfig, SimParams]) -> SimSession:
    plan, cfg, params = args
    return simulate_session(plan, cfg, params, make_vehicle(cfg, params))


def simulate_dataset(
    out: str | Path,
    cfg: ProtocolConfig | None = None,
    params: SimParams | None = None,
    *,
    zip: bool = False,
    force: bool = False,
    progress: bool = True,
    workers: int | None = None,
    shard: tuple[int, int] | None = None,
) -> Path:
    """Simulate every session of the protocol and write the data set, all or nothing.

    Sessions are independent (each has its own seeds), so they are generated in
    parallel and the bytes do not depend on the number of workers.

    Args:
        out: data set folder to create.
        cfg: the protocol (default: the paper's).
        params: physics parameters (default: documented defaults).
        zip: store sessions in brake_data_csv.zip.
        force: replace an existing non-empty folder once the new one is complete.
        progress: show a progress bar.
        workers: processes (default: the CPU count, at most 4).
        shard: ``(i, n)``: write only shard ``i`` of ``n`` into ``out``
            (:func:`brakedist.sim.shard.simulate_shard`); the data set is complete, byte for
            byte as one run writes it, once all ``n`` are written, in any order or at once.

    Returns:
        The data set folder.
    """
    cfg = cfg or ProtocolConfig()
    params = params or SimParams()
    cfg.check()
    for s in cfg.surfaces:
        params.surface(s)
    out = Path(out)
    if shard is not None:
        if zip or force:
            raise InputError("--shard writes a folder data set: no --zip or --force with it")
        from brakedist.sim.shard import simulate_shard

        return simulate_shard(out, cfg, params, shard, progress=progress, workers=workers)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not force:
        raise InputError("exists and is not empty (pass --force to replace it)", out)
    plans = plan_sessions(cfg)
    workers = workers or min(4, os.cpu_count() or 1)
    sessions: list[SimSession] = []

    from rich.progress import Progress  # rich loads only when simulating, not on import

    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("simulating sessions", total=len(plans))
        jobs = [(p, cfg, params) for p in plans]
        if workers > 1 and len(plans) > 1:
            with ProcessPoolExecutor(workers) as pool:
                for s in pool.map(_one, jobs):
                    sessions.append(s)
                    bar.advance(task)
        else:
            for job in jobs:
                sessions.append(_one(job))
                bar.advance(task)
        bar.update(task, description="writing CSV files")
        entries, truth = _rows(sessions)

        def signals():
            for s in sessions:
                yield s.plan.file, s.signal_g
                s.signal_g = None  # free as we go

        path = write_dataset(out, entries, signals(), cfg.sample_rate, truth, zip=zip, force=force)
    # The recipe beside the data, so a data set says how it was made.
    write_text_atomic(path / "simulation.json", _recipe_text(cfg, params))
    return path


def _recipe_text(cfg: ProtocolConfig, params: SimParams) -> str:
    recipe = {"protocol": asdict(cfg), "params": params.to_dict(), "generator": "brakedist"}
    return json.dumps(recipe, indent=1, default=list)


def _rows(sessions: list[SimSession]) -> tuple[list[SessionEntry], list[TruthRow]]:
    """data_entry.csv and truth.csv rows of simulated sessions, in their order."""
    entries = [
        SessionEntry(
            label_ft=s.label_ft,
            file=s.plan.file,
            valid_start=s.valid_start,
            valid_stop=s.valid_stop,
            speed_mph=s.plan.speed_mph,
            surface=s.plan.surface,
        )
        for s in sessions
    ]
    truth = [
        TruthRow(
            file=s.plan.file,
            surface=s.plan.surface,
            speed_mps=round(s.speed_mps, 6),
            mu=round(s.mu, 6),
            true_distance_ft=round(s.true_distance_ft, 4),
            expected_distance_ft=round(s.expected_distance_ft, 4),
        )
        for s in sessions
    ]
    return entries, truth
