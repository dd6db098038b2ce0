"""Data-parallel training: the strategy fit() hands Lightning, and its ranks' failures.

Lightning's ``ddp`` launcher re-runs the command line once per further device and watches
those children; when one fails it SIGKILLs every process, itself included (exit 137, no
message). Here the first process watches them itself (:class:`WatchedLauncher`): a child
that fails stops the other children, and this process ends with the child's exit status
(the child printed its own line), its run folder undone as after any failure. Under
torchrun or SLURM every rank is started from outside; a rank that loses the others ends
in one line too (:func:`run_fit`). Every wait between ranks is bounded
(:func:`brakedist.ranks.timeout_s`).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from datetime import timedelta
from typing import Any

import lightning.pytorch as pl
import torch
from lightning.fabric.utilities.distributed import _set_num_threads_if_needed
from lightning.pytorch.strategies import DDPStrategy
from lightning.pytorch.strategies.launchers.multiprocessing import _MultiProcessingLauncher
from lightning.pytorch.strategies.launchers.subprocess_script import _SubprocessScriptLauncher

from brakedist.errors import InputError, PeerFailure
from brakedist.ranks import abort, current_launch, timeout_s
from brakedist.train.callbacks import quiet_lightning
from brakedist.train.config import TrainConfig

#: How often the first process looks at the children it started, seconds.
POLL_S = 0.2
#: How long the first process may take to come down by itself once a child failed (its
#: next collective operation fails at once) before it is ended where it waits.
GRACE_S = 10.0


def _status_line(rank: int, code: int) -> tuple[int, str]:
    """The exit status and the line for a child that ended with ``code`` ("" where the
    child printed its own: our CLI's 2 and 1)."""
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return 1, f"training process {rank} was killed by {name}; the others were stopped"
    if code in (1, 2):
        return code, ""
    return 1, f"training process {rank} stopped with exit status {code}; the others were stopped"


class _Watch(threading.Thread):
    """Polls the children; on the first failure stops the rest and records it."""

    def __init__(self, procs: list[subprocess.Popen]):
        super().__init__(daemon=True, name="brakedist-rank-watch")
        self.procs = procs
        self.failed: tuple[int, str] | None = None  # (exit status, line)
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.wait(POLL_S):
            codes = [p.poll() for p in self.procs]
            bad = [(i + 1, c) for i, c in enumerate(codes) if c not in (None, 0)]
            if bad:
                self.failed = _status_line(*bad[0])
                _kill(self.procs)
                # The main thread normally fails at its next collective operation and
                # ends through run_fit; where it waits for the dead child in a rendezvous,
                # nothing in Python can reach it.
                if not self.done.wait(GRACE_S):
                    abort(*self.failed)
                return
            if all(c == 0 for c in codes):
                return


def _kill(procs: list[subprocess.Popen]) -> None:
    # SIGKILL, as Lightning: a rank blocked in a collective ignores SIGTERM (Lightning's
    # handler broadcasts to the others first). The children write nothing of their own.
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
    for p in procs:
        p.wait()


#: What Lightning's launcher sets in this process's environment for its children (and
#: that would make a later fit here think a launcher had started it).
_LAUNCH_VARS = ("MASTER_ADDR", "MASTER_PORT", "NODE_RANK", "LOCAL_RANK", "WORLD_SIZE")


class WatchedLauncher(_SubprocessScriptLauncher):
    """Lightning's ``ddp`` launcher with the children watched by :class:`_Watch`; once they
    are gone this process's environment is as before, so a later fit starts its own."""

    watch: _Watch | None = None
    _env_before: dict[str, str | None] | None = None

    def launch(self, function: Any, *args: Any, trainer: pl.Trainer | None = None, **kw: Any):
        """Start the children (where no launcher did), then run ``function`` here."""
        self.cluster_environment.validate_settings(
            num_devices=self.num_processes, num_nodes=self.num_nodes
        )
        if not self.cluster_environment.creates_processes_externally:
            self._env_before = {k: os.environ.get(k) for k in _LAUNCH_VARS}
            self._call_children_scripts()
            self.watch = _Watch(self.procs)
            self.watch.start()
        _set_num_threads_if_needed(num_processes=self.num_processes)
        return function(*args, **kw)

    def failure(self, wait_s: float) -> tuple[int, str] | None:
        """The first child's failure (exit status, line), waiting up to ``wait_s`` for one
        to show: a collective operation fails at once when a child dies, before the
        watch's next look."""
        deadline = time.monotonic() + wait_s
        while True:
            if self.watch is None:
                return None
            if self.watch.failed is not None:
                return self.watch.failed
            bad = [(i + 1, c) for i, p in enumerate(self.procs) if (c := p.poll()) not in (None, 0)]
            if bad:
                return _status_line(*bad[0])
            if time.monotonic() >= deadline:
                return None
            time.sleep(POLL_S / 4)

    def stop_children(self) -> None:
        """Stop watching and end the children (this process failed by itself)."""
        if self.watch is not None:
            self.watch.done.set()
        _kill(self.procs)
        self._restore_env()

    def _restore_env(self) -> None:
        for key, value in (self._env_before or {}).items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        self._env_before = None

    def join_children(self) -> None:
        """Wait for the children to end (they do once training is over); a failed one, or
        one still running after the timeout, is a :class:`PeerFailure`."""
        if self.watch is None:
            return
        wait_s = timeout_s()
        try:
            codes = [p.wait(wait_s) for p in self.procs]
        except subprocess.TimeoutExpired:
            self.stop_children()
            raise PeerFailure(f"a training process did not end within {wait_s:g} s") from None
        self.watch.done.set()
        self._restore_env()
        failed = self.watch.failed
        bad = [(i + 1, c) for i, c in enumerate(codes) if c != 0]
        if failed is None and bad:
            failed = _status_line(*bad[0])
        if failed is not None:
            raise PeerFailure(failed[1], failed[0])


class QuietSpawnLauncher(_MultiProcessingLauncher):
    """Lightning's ``ddp_spawn`` launcher whose spawned ranks keep this process's quiet.

    A spawned process starts with Lightning's logging and Python's warnings as imported,
    so its info lines and warnings would reach stderr under ``--quiet``; here every rank
    but 0 is quiet, and rank 0 where this process is.
    """

    def __init__(self, strategy: DDPStrategy, quiet: bool):
        super().__init__(strategy, start_method="spawn")
        self.quiet = quiet

    def _wrapping_function(self, process_idx: int, *args: Any, **kw: Any) -> None:
        with quiet_lightning(self.quiet or process_idx != 0):
            super()._wrapping_function(process_idx, *args, **kw)


class BrakedistDDP(DDPStrategy):
    """Lightning's ``ddp`` and ``ddp_spawn`` strategies with our launchers:
    :class:`WatchedLauncher` and :class:`QuietSpawnLauncher`.

    Args:
        quiet: whether this process is quiet (``fit(progress=False)``).
        **kw: :class:`~lightning.pytorch.strategies.DDPStrategy`'s arguments.
    """

    def __init__(self, quiet: bool, **kw: Any):
        super().__init__(**kw)
        self.quiet = quiet

    def _configure_launcher(self) -> None:
        if self._start_method == "spawn":
            self._launcher = QuietSpawnLauncher(self, self.quiet)
        else:
            self._launcher = WatchedLauncher(
                self.cluster_environment, self.num_processes, self.num_nodes
            )


def _interactive() -> bool:
    # Lightning's own test: in a notebook "auto" picks ddp_fork (ddp cannot re-run a cell).
    return hasattr(sys, "ps1") or bool(sys.flags.interactive)


def strategy_for(cfg: TrainConfig, name: str | None, quiet: bool) -> Any:
    """The strategy to hand the Trainer for ``trainer_kwargs``' strategy ``name``.

    Several processes: ``ddp`` (or ``auto``) and ``ddp_spawn`` as :class:`BrakedistDDP`,
    with the bounded timeout. Anything else is passed on as it is.

    Args:
        cfg: the training configuration.
        name: the strategy ``trainer_kwargs`` chose, or None (not set: one process).
        quiet: whether this process is quiet (no progress).

    Raises:
        InputError: a launch that does not match ``cfg`` (see :func:`check_launch`).
    """
    check_launch(cfg)
    world = cfg.devices * cfg.nodes
    if name is None or world == 1 or (name == "auto" and _interactive()):
        return name
    start = "spawn" if name == "ddp_spawn" else "popen"
    return BrakedistDDP(quiet, start_method=start, timeout=timedelta(seconds=timeout_s()))


def check_launch(cfg: TrainConfig) -> None:
    """Refuse settings that disagree with the launcher that started this process.

    Raises:
        InputError: started by torchrun or SLURM with another number of processes than
            ``devices x nodes``, or with ``ddp_spawn`` (each rank would spawn its own).
    """
    launch = current_launch()
    if launch.launcher not in ("torchrun", "slurm"):
        return
    world = cfg.devices * cfg.nodes
    if launch.world != world:
        raise InputError(
            f"{launch.launcher} started {launch.world} processes, but --devices x --nodes "
            f"is {world}; give the numbers it was started with"
        )
    if world > 1 and cfg.strategy == "ddp_spawn":
        raise InputError(
            f"--strategy ddp_spawn spawns processes of its own; under {launch.launcher} "
            "use --strategy ddp"
        )


def _lost_peer(err: BaseException) -> bool:
    """Whether ``err`` is torch.distributed losing another rank (or timing out on it)."""
    if isinstance(err, torch.distributed.DistError):
        return True
    # gloo's transport errors are plain RuntimeErrors naming its source file.
    return isinstance(err, RuntimeError) and "gloo" in str(err)


def run_fit(trainer: pl.Trainer, *args: Any, **kw: Any) -> None:
    """``trainer.fit``, with the ranks of a distributed training coming down together.

    Rank 0 under Lightning's launcher: a failed child ends this process with the child's
    status; a failure here ends the children. Any rank: losing the other ranks (their
    exit, or the bounded timeout) is one line. After a training all ranks meet once, so
    that rank 0 goes on (writes, releases the folder) only when every rank is done.

    Raises:
        PeerFailure: another rank failed or could not be reached.
    """
    launcher = trainer.strategy.launcher
    watched = launcher if isinstance(launcher, WatchedLauncher) else None
    try:
        trainer.fit(*args, **kw)
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            torch.distributed.barrier()
            torch.distributed.destroy_process_group()
    except BaseException as err:
        if watched is not None:  # a Ctrl-C too: the children must not outlive this one
            lost = isinstance(err, Exception) and _lost_peer(err)
            failed = watched.failure(GRACE_S if lost else 0.0)
            watched.stop_children()
            if failed is not None:
                raise PeerFailure(failed[1], failed[0]) from None
        if isinstance(err, torch.multiprocessing.ProcessExitedException):  # ddp_spawn
            raise PeerFailure(f"a training process stopped ({err})") from None
        if isinstance(err, Exception) and _lost_peer(err):
            raise PeerFailure(
                "lost contact with the other training processes (one stopped, or none "
                f"answered within {timeout_s():g} s)"
                if current_launch().main
                else ""
            ) from None
        raise
    if watched is not None:
        watched.join_children()
