"""Sharded simulation: ``simulate OUT --shard i/n`` from any number of jobs into one folder.

Shard ``i`` of ``n`` simulates sessions ``i, i + n, i + 2n, ...`` of the schedule (every
session has its own seeds, so a session's bytes do not depend on who simulates it),
writes each session CSV atomically into ``OUT/brake_data_csv/``, then its rows of
data_entry.csv and truth.csv as ``OUT/.shards/part-i.json``. Whichever shard finishes
last (or ``simulate OUT --merge``) assembles data_entry.csv, truth.csv and
simulation.json in schedule order and removes ``OUT/.shards``: the folder then holds
exactly the bytes one run writes. data_entry.csv is written last, so its presence means
the data set is complete.

Every step that reads or changes the shared state (``OUT/.shards``, the index files)
holds an exclusive lock: ``flock`` on the OUT folder itself where the OS has it (no lock
file left behind; the kernel drops it if a job dies), else a ``filelock`` file beside
OUT. Shards may run in any order, at once, or again (a rerun rewrites the same bytes).
The first shard records the recipe (protocol, physics parameters, shard count); a shard
of another recipe refuses to write into the folder.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path

from brakedist.data.index_files import entry_csv_text, truth_csv_text
from brakedist.data.layout import SESSIONS_DIR, SessionEntry, TruthRow
from brakedist.data.writer import write_session_csv
from brakedist.errors import InputError
from brakedist.io import write_text_atomic
from brakedist.pool import default_workers
from brakedist.sim.batch import index_rows, recipe_text, simulate_many
from brakedist.sim.params import SimParams
from brakedist.sim.plan import ProtocolConfig, plan_sessions

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None

SHARD_DIR = ".shards"

__all__ = ["SHARD_DIR", "merge_shards", "parse_shard", "simulate_shard"]


def parse_shard(text: str) -> tuple[int, int]:
    """``"i/n"`` -> ``(i, n)``, with ``0 <= i < n`` (shards are numbered from 0).

    Args:
        text: the ``--shard`` value, e.g. ``"0/4"`` (a job array's task id over its size).

    Raises:
        InputError: not of that form.
    """
    try:
        i_text, n_text = text.split("/")
        i, n = int(i_text), int(n_text)
    except ValueError:
        raise InputError(f"--shard must be I/N (e.g. 0/4), got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise InputError(f"--shard I/N needs 0 <= I < N, got {text!r}")
    return i, n


@contextmanager
def _locked(out: Path) -> Iterator[None]:
    """Hold the folder's exclusive lock (``flock`` on OUT, else a filelock beside it)."""
    if fcntl is not None:
        fd = os.open(out, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)  # releases the lock
        return
    from filelock import FileLock  # only where the OS has no flock

    with FileLock(str(out.parent / f".{out.name}.lock")):
        yield


def _plan_record(cfg: ProtocolConfig, params: SimParams, n: int) -> dict:

    return {"recipe": recipe_text(cfg, params), "shards": n, "sessions": len(plan_sessions(cfg))}


def _claim(out: Path, record: dict) -> None:
    """Record the recipe in a new folder, or check it against the one recorded."""
    state = out / SHARD_DIR
    if (out / "data_entry.csv").exists():
        raise InputError("is already a complete data set", out)
    plan = state / "plan.json"
    if plan.is_file():
        if json.loads(plan.read_text()) != record:
            raise InputError(
                "holds shards of another simulation (other options, seed or shard count)", out
            )
        return
    if any(p.name != SHARD_DIR for p in out.iterdir()):
        raise InputError("exists and is not empty (and holds no shards)", out)
    write_text_atomic(plan, json.dumps(record))


def _simulated(jobs: list, workers: int, progress: bool, label: str):
    from rich.progress import Progress  # rich's bar loads only when a shard runs

    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task(label, total=len(jobs))
        for s in simulate_many(jobs, workers):
            bar.advance(task)
            yield s


def simulate_shard(
    out: str | Path,
    cfg: ProtocolConfig,
    params: SimParams,
    shard: tuple[int, int],
    *,
    progress: bool = True,
    workers: int | None = None,
) -> Path:
    """Simulate and write shard ``i`` of ``n`` into ``out``; assemble the index if last.

    Args:
        out: the data set folder shared by all shards (created if absent).
        cfg: the protocol (the same for every shard).
        params: physics parameters (the same for every shard).
        shard: ``(i, n)``.
        progress: show a progress bar.
        workers: processes (default: the CPU count, at most 4).

    Returns:
        The data set folder (complete once every shard is in: data_entry.csv exists).

    Raises:
        InputError: bad shard, a folder holding something else or another recipe's
            shards, or a folder already complete.
    """
    i, n = shard
    if n < 1 or not 0 <= i < n:
        raise InputError(f"shard {i}/{n}: needs 0 <= i < n")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a folder", out)
    out.mkdir(parents=True, exist_ok=True)
    record = _plan_record(cfg, params, n)
    with _locked(out):
        _claim(out, record)
    plans = plan_sessions(cfg)
    mine = plans[i::n]
    sessions_dir = out / SESSIONS_DIR
    sessions_dir.mkdir(exist_ok=True)
    workers = workers or default_workers()
    entries: list[SessionEntry] = []
    truth: list[TruthRow] = []
    jobs = [(p, cfg, params) for p in mine]
    for s in _simulated(jobs, workers, progress, f"simulating shard {i}/{n}"):
        write_session_csv(sessions_dir / s.plan.file, s.signal_g, cfg.sample_rate)
        s.signal_g = None
        e, t = index_rows([s])
        entries += e
        truth += t
    part = {
        "shard": i,
        "index": [p.index for p in mine],
        "entries": [asdict(e) for e in entries],
        "truth": [asdict(t) for t in truth],
    }
    with _locked(out):
        _claim(out, record)  # still ours: nobody completed or replaced it meanwhile
        write_text_atomic(out / SHARD_DIR / f"part-{i}.json", json.dumps(part))
    merge_shards(out, missing_ok=True)
    return out


def merge_shards(out: str | Path, missing_ok: bool = False) -> bool:
    """Assemble data_entry.csv, truth.csv and simulation.json once every shard is in.

    Args:
        out: the data set folder the shards wrote into.
        missing_ok: return False when shards are missing instead of raising.

    Returns:
        True if the data set is complete (now or already).

    Raises:
        InputError: no shards in ``out``, or (unless ``missing_ok``) shards missing.
    """
    out = Path(out)
    if not out.is_dir():
        raise InputError("no such folder", out)
    with _locked(out):
        state = out / SHARD_DIR
        if (out / "data_entry.csv").exists():
            shutil.rmtree(state, ignore_errors=True)  # a merge cut short after the index
            return True
        plan_file = state / "plan.json"
        if not plan_file.is_file():
            raise InputError("holds no shards (was it written with --shard?)", out)
        record = json.loads(plan_file.read_text())
        n = int(record["shards"])
        missing = [k for k in range(n) if not (state / f"part-{k}.json").is_file()]
        if missing:
            if missing_ok:
                return False
            shown = ", ".join(f"{k}/{n}" for k in missing[:10])
            raise InputError(f"shards not written yet: {shown}", out)
        rows: list[tuple[int, SessionEntry, TruthRow]] = []
        for k in range(n):
            part = json.loads((state / f"part-{k}.json").read_text())
            for idx, e, t in zip(part["index"], part["entries"], part["truth"], strict=True):
                rows.append((int(idx), SessionEntry(**e), TruthRow(**t)))
        rows.sort(key=lambda r: r[0])
        if [r[0] for r in rows] != list(range(int(record["sessions"]))):
            raise InputError("shard parts do not cover the schedule exactly once", out)
        write_text_atomic(out / "truth.csv", truth_csv_text([r[2] for r in rows]))
        write_text_atomic(out / "simulation.json", record["recipe"])
        # Last: its presence means the data set is complete.
        write_text_atomic(out / "data_entry.csv", entry_csv_text([r[1] for r in rows]))
        shutil.rmtree(state, ignore_errors=True)
    return True
