"""The tracker's out-of-session judgement on folds of sessions (``oos_folds``), and the
log-spectrum shift it leans on."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from brakedist.data import build_windows, gather, load_dataset
from brakedist.models.contract import window_meta
from brakedist.models.ordertrack import OrderTrackConfig
from brakedist.models.ordertrack.fit import _fold_fine, _training, session_folds
from brakedist.models.ordertrack.logspec import _shift_reference, shift
from brakedist.models.registry import create_model
from brakedist.sim import ProtocolConfig, SimParams, simulate_dataset
from brakedist.units import MPH

RATE = 5000.0
LENGTH = 1258  # 0.25 s


@pytest.mark.parametrize("scale", [0.4, 3.0, 700.0, 5000.0])
def test_shift_by_slices_is_the_index_array_shift_bit_for_bit(scale):
    rng = np.random.default_rng(int(scale))
    S = rng.standard_normal((40, 3, 900)).astype(np.float32)
    S[3, 1, 100:200] = np.nan  # a hole travels with the row
    bins = rng.uniform(-scale, scale, 40)
    bins[:4] = [0.0, 2.0, -899.0, 899.5]  # whole shifts, and off the grid
    np.testing.assert_array_equal(shift(S, bins), _shift_reference(S, bins))


@pytest.mark.parametrize("scale", [0.4, 3.0, 899.5])
def test_one_row_shifted_by_many_is_the_shift_of_its_copies_bit_for_bit(scale):
    # A template moved to each window's speed (fit's fixed part) is read without N copies.
    rng = np.random.default_rng(int(scale * 10))
    T = rng.standard_normal((3, 900)).astype(np.float32)
    bins = rng.uniform(-scale, scale, 30)
    bins[:3] = [0.0, -899.0, 899.5]
    copies = np.broadcast_to(T, (30, 3, 900)).copy()
    np.testing.assert_array_equal(shift(T, bins), _shift_reference(copies, bins))


def test_session_folds_deal_every_surfaces_sessions_evenly():
    tr = SimpleNamespace(n_sessions=11, names=["a", "b"], s_inv=np.array([0] * 7 + [1] * 4))
    fold = session_folds(tr, 3)
    for j, n in ((0, 7), (1, 4)):
        counts = np.bincount(fold[tr.s_inv == j], minlength=3)
        assert counts.sum() == n and counts.max() - counts.min() <= 1
    np.testing.assert_array_equal(fold, session_folds(tr, 3))  # the same deal every fit


def test_the_registry_gives_the_context_tracker_folds_and_leaves_ordertrack_as_it_was():
    assert create_model("ordertrack+context", LENGTH, RATE).config.oos_folds == 5
    assert create_model("ordertrack", LENGTH, RATE).config.oos_folds == 0


@pytest.fixture(scope="module")
def training(tmp_path_factory):
    out = tmp_path_factory.mktemp("folds") / "d"
    cfg = ProtocolConfig(sessions_per_surface=5, sample_rate=RATE, seed=4)
    ds = load_dataset(simulate_dataset(out, cfg, SimParams(), progress=False))
    table = build_windows(ds, range(ds.n_sessions), LENGTH)
    meta = window_meta(ds, table)
    cfg = OrderTrackConfig(oos_folds=2)
    surfaces = np.asarray(meta.surface).astype(str)
    tr = _training(
        gather(ds, table), meta.groups, surfaces, sorted(set(surfaces.tolist())),
        meta.speed_mph * MPH, RATE, cfg,
    )  # fmt: skip
    cvp = np.log(tr.v_nominal[tr.inv])  # the search's centre: any fixed speed will do
    return tr, cfg, cvp


def test_a_folds_speeds_come_from_templates_that_never_saw_the_fold(training):
    tr, cfg, cvp = training
    fold = session_folds(tr, cfg.oos_folds)
    v0, _ = _fold_fine(tr, cfg, cvp, 0.05)
    s_me = 0
    mate = next(s for s in range(tr.n_sessions) if s != s_me and fold[s] == fold[s_me])
    other = next(s for s in range(tr.n_sessions) if fold[s] != fold[s_me])
    rng = np.random.default_rng(0)

    def scrambled(session):
        S = tr.S.copy()
        rows = tr.inv == session
        S[rows] = rng.standard_normal(S[rows].shape).astype(np.float32)
        return replace(tr, S=S)

    me = tr.inv == s_me
    # A session of the same fold is read, never learned from: the speeds of s_me stand.
    v_mate, _ = _fold_fine(scrambled(mate), cfg, cvp, 0.05)
    np.testing.assert_array_equal(v_mate[me], v0[me])
    # A session of another fold is learned from: scrambling it moves s_me's speeds.
    v_other, _ = _fold_fine(scrambled(other), cfg, cvp, 0.05)
    assert not np.array_equal(v_other[me], v0[me])
