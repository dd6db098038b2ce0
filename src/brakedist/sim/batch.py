"""What the whole-set writer and the shard writer share: one session's job, the pool that
runs them, the recipe and the index rows of simulated sessions (a module of its own, so the
two import no loop)."""

from __future__ import annotations

import ctypes
import json
import multiprocessing
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict

from brakedist.data.layout import SessionEntry, TruthRow
from brakedist.sim.params import SimParams
from brakedist.sim.plan import ProtocolConfig, SessionPlan
from brakedist.sim.protocol import SimSession, make_vehicle, simulate_session


def simulate_one(args: tuple[SessionPlan, ProtocolConfig, SimParams]) -> SimSession:
    plan, cfg, params = args
    return simulate_session(plan, cfg, params, make_vehicle(cfg, params))


def simulate_many(jobs: list, workers: int) -> Iterator[SimSession]:
    """Each job's session, in order: in a pool of ``workers`` processes where there are more
    than one, whose workers never outlive the run.

    The pool is terminated when the run ends early: on an error, on Ctrl-C (the workers
    ignore SIGINT, so only this process reports it), and on SIGTERM, which raises here for
    the duration; a worker whose parent is killed outright (SIGKILL) is sent SIGTERM by
    the kernel (Linux's parent-death signal).

    Args:
        jobs: ``(plan, cfg, params)`` tuples.
        workers: processes; 1 runs the jobs here.
    """
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            yield simulate_one(job)
        return
    with _sigterm_raises(), multiprocessing.Pool(workers, initializer=_worker_init) as pool:
        # Pool.__exit__ terminates the workers, however the block is left.
        yield from pool.imap(simulate_one, jobs)


def _worker_init() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent reports Ctrl-C and ends us
    # A forked worker inherits the parent's SIGTERM handler, which Python runs only once
    # the current NumPy call returns: the default action ends the worker at once.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        try:  # prctl(PR_SET_PDEATHSIG, SIGTERM): a parent killed outright takes us along
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)
        except (OSError, AttributeError):
            pass


@contextmanager
def _sigterm_raises() -> Iterator[None]:
    """SIGTERM ends this process by an exception (exit 143), so that cleanup runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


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
