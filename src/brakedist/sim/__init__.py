"""The physics-grounded session simulator (the embedded default data set).

``simulate_dataset`` writes the paper's layout (data_entry.csv, brake_data_csv/,
truth.csv); see :mod:`brakedist.sim.protocol` for how one session is built and
:mod:`brakedist.sim.params` for every parameter with its unit and source.
"""

from __future__ import annotations

from pathlib import Path

from brakedist.data.writer import claim_output, write_dataset
from brakedist.errors import InputError
from brakedist.pool import default_workers
from brakedist.sim.batch import index_rows, recipe_text, simulate_many
from brakedist.sim.params import SimParams, load_params
from brakedist.sim.plan import ProtocolConfig, SessionPlan, plan_sessions, session_counts
from brakedist.sim.protocol import SimSession, simulate_session
from brakedist.sim.speedometer import check_params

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
    if cfg.speed_channel:
        check_params(params.speedometer)
    out = Path(out)
    if shard is not None:
        if zip or force:
            raise InputError("--shard writes a folder data set: no --zip or --force with it")
        # The shard writer loads only for --shard (its locks and part files).
        from brakedist.sim.shard import simulate_shard

        return simulate_shard(out, cfg, params, shard, progress=progress, workers=workers)
    # Claimed before the first session is simulated: a second simulate into the same
    # folder is refused now, not after minutes of work (or, worse, after replacing ours).
    with claim_output(out, force):
        return _simulate_into(
            out, cfg, params, zip=zip, force=force, progress=progress, workers=workers
        )


def _simulate_into(out: Path, cfg, params, *, zip: bool, force: bool, progress: bool, workers):
    """simulate_dataset's body, once ``out`` is claimed: simulate, then write it all."""
    plans = plan_sessions(cfg)
    workers = workers or default_workers()
    sessions: list[SimSession] = []

    from rich.progress import Progress  # rich loads only when simulating, not on import

    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("simulating sessions", total=len(plans))
        for s in simulate_many([(p, cfg, params) for p in plans], workers):
            sessions.append(s)
            bar.advance(task)
        bar.update(task, description="writing CSV files")
        entries, truth = index_rows(sessions)

        def signals():
            for s in sessions:
                yield s.plan.file, s.signal_g
                s.signal_g = None  # free as we go

        # The recipe beside the data, so a data set says how it was made; written with it.
        recipe = {"simulation.json": recipe_text(cfg, params)}
        return write_dataset(
            out, entries, signals(), cfg.sample_rate, truth, zip=zip, force=force, extra=recipe
        )
