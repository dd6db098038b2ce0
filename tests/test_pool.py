"""brakedist.pool: jobs in order, what they share handed over once per worker."""

from __future__ import annotations

import os

import pytest

from brakedist import pool

_SEEN: dict[str, int] = {}


def _remember(base: int) -> None:
    _SEEN["base"] = base


def _job(i: int) -> tuple[int, int]:
    return i + _SEEN["base"], os.getpid()


@pytest.mark.parametrize("workers", [1, 2])
def test_jobs_come_back_in_order_with_what_the_initializer_shared(workers):
    _SEEN.clear()
    got = list(pool.imap_ordered(_job, range(6), workers, _remember, (100,)))
    assert [v for v, _ in got] == [100, 101, 102, 103, 104, 105]
    pids = {pid for _, pid in got}
    # One worker runs them here; a pool runs them in its own processes.
    assert (pids == {os.getpid()}) == (workers == 1)


def test_an_error_in_a_worker_reaches_the_caller():
    _SEEN.clear()  # no initializer: the job's lookup fails in the worker
    with pytest.raises(KeyError):
        list(pool.imap_ordered(_job, range(3), 2))


def test_the_default_worker_count_is_the_cpus_at_most_four_and_one_where_unknown(monkeypatch):
    from brakedist import pool

    for cpus, want in ((None, 1), (1, 1), (2, 2), (16, pool.MAX_DEFAULT_WORKERS)):
        monkeypatch.setattr(pool.os, "cpu_count", lambda c=cpus: c)
        assert pool.default_workers() == want


def test_the_workers_are_forked_with_sigterm_held_and_this_thread_gets_it_back(monkeypatch):
    """A SIGTERM that terminate() sends a worker before its set-up must wait for it: so the
    pool is made (its workers forked) with SIGTERM blocked, and the mask is as it was after."""
    import multiprocessing
    import signal

    seen = []
    real = multiprocessing.Pool

    def recording_pool(*a, **kw):
        seen.append(signal.SIGTERM in signal.pthread_sigmask(signal.SIG_BLOCK, set()))
        return real(*a, **kw)

    monkeypatch.setattr(pool.multiprocessing, "Pool", recording_pool)
    _SEEN.clear()
    with pytest.raises(KeyError):
        list(pool.imap_ordered(_job, range(3), 2))
    assert seen == [True]
    assert signal.SIGTERM not in signal.pthread_sigmask(signal.SIG_BLOCK, set())


def test_a_sigterm_that_came_before_a_workers_set_up_ends_it_there():
    """What a forked worker meets: the parent's raising handler, SIGTERM held and already
    sent. Its set-up resets the handler and lets the signal through: the worker dies of it
    (with the handler reset while the signal was not held, Python dropped it: the hang)."""
    import signal

    pid = os.fork()
    if pid == 0:  # the worker
        try:
            signal.signal(signal.SIGTERM, lambda s, f: os._exit(3))  # the parent's, inherited
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
            os.kill(os.getpid(), signal.SIGTERM)  # terminate() came early
            pool._worker_init(None, ())
        finally:
            os._exit(0)  # lived on: what the hang was
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGTERM
