"""What the whole-set writer and the shard writer share: one session's job, the pool that
runs them, the recipe and the index rows of simulated sessions (a module of its own, so the
two import no loop)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import asdict

from brakedist.data.layout import SessionEntry, TruthRow
from brakedist.pool import imap_ordered
from brakedist.sim.params import SimParams
from brakedist.sim.plan import ProtocolConfig, SessionPlan
from brakedist.sim.protocol import SimSession, make_vehicle, simulate_session


def simulate_one(args: tuple[SessionPlan, ProtocolConfig, SimParams]) -> SimSession:
    plan, cfg, params = args
    return simulate_session(plan, cfg, params, make_vehicle(cfg, params))


def simulate_many(jobs: list, workers: int) -> Iterator[SimSession]:
    """Each job's session, in order: in a pool of ``workers`` processes where there are more
    than one (:func:`brakedist.pool.imap_ordered`).

    Args:
        jobs: ``(plan, cfg, params)`` tuples.
        workers: processes; 1 runs the jobs here.
    """
    return imap_ordered(simulate_one, jobs, workers)


def recipe_text(cfg: ProtocolConfig, params: SimParams) -> str:
    recipe = {"protocol": asdict(cfg), "params": params.to_dict(), "generator": "brakedist"}
    return json.dumps(recipe, indent=1, default=list)


def index_rows(sessions: list[SimSession]) -> tuple[list[SessionEntry], list[TruthRow]]:
    """data_entry.csv and truth.csv rows of simulated sessions, in their order."""
    entries = [
        SessionEntry(
            label_ft=s.label_ft,
            file=s.plan.file,
            valid_start=s.valid_start,
            valid_stop=s.valid_stop,
            speed_mph=s.plan.speed_mph,
            surface=s.plan.surface,
            measured_speed_mph=s.measured_speed_mph,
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
