"""A pool of worker processes whose workers never outlive the run: the simulator's sessions
and the robustness table's rows are independent jobs, run side by side where there are cores.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import TypeVar

J = TypeVar("J")
R = TypeVar("R")

#: The most processes (or threads) a side-by-side stage starts by default (the simulator's
#: sessions, the table's rows, the trackers' folds, the peer's transform, loading sessions):
#: a cap each of them had written out alike; memory grows with each worker, and these
#: machines have 2 cores, so no larger count was ever measured.
MAX_DEFAULT_WORKERS = 4


def default_workers() -> int:
    """Workers a stage starts unless told: the CPU count, at most
    :data:`MAX_DEFAULT_WORKERS` (1 where the count is unknown)."""
    return min(MAX_DEFAULT_WORKERS, os.cpu_count() or 1)


def imap_ordered(
    fn: Callable[[J], R],
    jobs: Iterable[J],
    workers: int,
    initializer: Callable[..., None] | None = None,
    initargs: tuple = (),
) -> Iterator[R]:
    """``fn(job)`` for each job, in the jobs' order: in a pool of ``workers`` processes
    where there are more than one job and worker, here otherwise. A free worker takes the
    next job, so put the longest first.

    The pool is terminated when the run ends early: on an error, on Ctrl-C (the workers
    ignore SIGINT, so only this process reports it), and on SIGTERM, which raises here for
    the duration; a worker whose parent is killed outright (SIGKILL) is sent SIGTERM by
    the kernel (Linux's parent-death signal).

    Args:
        fn: a module-level function (it is pickled by name).
        jobs: its arguments, one a job (picklable).
        workers: processes; 1 runs the jobs here.
        initializer: called with ``initargs`` once in each worker (here too, when the jobs
            run here) before its first job: what every job reads, handed over once (a
            forked worker inherits it without a copy), not with each job.
        initargs: its arguments.
    """
    jobs = list(jobs)
    if workers <= 1 or len(jobs) <= 1:
        if initializer is not None:
            initializer(*initargs)
        for job in jobs:
            yield fn(job)
        return
    init = (initializer, initargs)
    with _sigterm_raises():
        with _held(signal.SIGTERM):  # the workers are forked with it held (_worker_init)
            pool = multiprocessing.Pool(workers, initializer=_worker_init, initargs=init)
        with pool:
            # Pool.__exit__ terminates the workers, however the block is left; once every
            # result is in, they are told to finish and waited for instead (no signal needed).
            yield from pool.imap(fn, jobs)
            pool.close()
            pool.join()


def _worker_init(initializer: Callable[..., None] | None, initargs: tuple) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent reports Ctrl-C and ends us
    # A forked worker inherits the parent's SIGTERM handler, which Python runs only once
    # the current NumPy call returns: the default action ends the worker at once.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # It is forked with SIGTERM held (imap_ordered), so one that terminate() sent before
    # this point waits in the kernel and ends the worker here. Were it not held, the
    # inherited handler would take it, and Python drops a signal whose handler was reset
    # before it ran: the worker lived on and terminate()'s join waited for ever (a test of
    # the pool hung so, one run in many). Nor may a mask inherited from the forking thread
    # hold it back now.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM, signal.SIGINT})
    if sys.platform.startswith("linux"):
        try:  # prctl(PR_SET_PDEATHSIG, SIGTERM): a parent killed outright takes us along
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)
        except (OSError, AttributeError):
            pass
    if initializer is not None:
        initializer(*initargs)


@contextmanager
def _held(signum: int) -> Iterator[None]:
    """``signum`` blocked in this thread for the block (its mask as it was after): one that
    arrives meanwhile waits, and processes forked meanwhile start with it blocked."""
    before = signal.pthread_sigmask(signal.SIG_BLOCK, {signum})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, before)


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
