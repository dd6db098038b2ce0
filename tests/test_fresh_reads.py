"""The fresh stage reads every fold's trackers side by side in a pool: the same details as
one read here, in the order the folds are scored."""

from __future__ import annotations

import numpy as np
import pytest

from brakedist.data import build_windows, gather, load_dataset
from brakedist.experiments.fresh import _FreshSet, tracker_reads
from brakedist.models.contract import fit_windows
from brakedist.models.ordertrack.vehicle_check import apply_vehicle_check
from brakedist.sim import ProtocolConfig, SimParams, simulate_dataset

RATE = 5000.0
LENGTH = 1258  # 0.25 s


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    root = tmp_path_factory.mktemp("fresh_reads")
    sets = []
    for seed in (3, 1003):
        cfg = ProtocolConfig(sessions_per_surface=3, sample_rate=RATE, seed=seed, car_seed=3)
        sets.append(load_dataset(simulate_dataset(root / str(seed), cfg, SimParams(),
                                                  progress=False)))  # fmt: skip
    train, fresh = sets
    table = build_windows(train, range(train.n_sessions), LENGTH)
    trackers = {
        name: fit_windows(name, train, table) for name in ("ordertrack", "ordertrack+context")
    }
    ft = build_windows(fresh, range(fresh.n_sessions), LENGTH, hop=LENGTH)
    return trackers, _FreshSet(fresh, ft, gather(fresh, ft))


def test_the_pooled_reads_are_each_trackers_own_read(fitted):
    trackers, fresh = fitted
    by_fold = {name: {0: t, 3: t} for name, t in trackers.items()}
    got = tracker_reads(by_fold, fresh)
    assert list(got) == [(n, f) for n in reversed(list(by_fold)) for f in (0, 3)]
    for (name, _), (det, verdict) in got.items():
        t = trackers[name]
        x = fresh.x if not t.context_samples else gather(fresh.fds, fresh.table, t.context_samples)
        want, want_verdict = apply_vehicle_check(t.predict_details(x), t.config)
        assert verdict == want_verdict
        assert set(det) == set(want)
        for key in want:
            np.testing.assert_array_equal(det[key], want[key], err_msg=f"{name} {key}")
