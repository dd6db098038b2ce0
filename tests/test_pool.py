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
