"""The order tracker's coarse speed (``models.ordertrack.coarse``) and the templates' agreement
(``models.ordertrack.match._agree``), on the synthetic car of ``test_ordertrack``."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from brakedist.models.ordertrack.coarse import fit_coarse, knn_log_speed
from brakedist.models.ordertrack.config import OrderTrackConfig
from test_ordertrack import _bias_coarse, fitted  # noqa: F401  (the module's fixture)


def test_knn_is_the_weighted_mean_of_the_nearest_rows():
    rng = np.random.default_rng(1)
    Z, lv, Q = rng.normal(size=(200, 6)), rng.normal(size=200), rng.normal(size=(30, 6))
    got = knn_log_speed(Z, lv, Q, 7)
    for q, g in zip(Q, got, strict=True):  # a plain sort, row by row
        d = np.linalg.norm(Z - q, axis=1)
        i = np.argsort(d)[:7]
        assert np.isclose(g, np.sum(lv[i] / d[i]) / np.sum(1 / d[i]), rtol=1e-9)
    # a training row reads its own value; k above N uses every row
    assert np.isclose(knn_log_speed(Z, lv, Z[:1], 7)[0], lv[0], atol=1e-6)
    assert np.isfinite(knn_log_speed(Z[:3], lv[:3], Q, 10)).all()


def test_the_neighbours_read_each_session_from_every_other_session():
    """Twelve sessions at six speeds, two a speed, each speed's band levels its own: read
    from every other session, each window finds its twin session at distance 0 and reads
    its speed exactly. Two of the pairs (sessions 0 and 5, 1 and 6) are where
    scikit-learn's five group folds deal 12 equal sessions into one fold, which no
    neighbour then reaches: the folds' read (the one the fallback was judged on before)
    fails this test; their spread still sets the fine search's width."""
    rng = np.random.default_rng(3)
    speed = np.array([0, 1, 2, 3, 4, 0, 1, 5, 2, 3, 4, 5])  # session -> speed level
    groups = np.repeat(np.arange(12), 5)  # 5 windows a session
    lv = np.log(8.0 + speed[groups])
    feats = np.eye(6)[speed[groups]] * 10.0 + 1e-3 * rng.normal(size=(60, 6))
    cfg = OrderTrackConfig()
    cvp, sigma, arrays = fit_coarse(feats, lv, groups, cfg, feats.mean(0), feats.std(0))
    assert np.allclose(cvp, lv, atol=1e-3)
    assert np.array_equal(arrays["coarse_logv"], lv)  # prediction reads every window
    # the folds' read: with a session's twin in its fold, its speed is out of reach
    Z = (feats - feats.mean(0)) / feats.std(0)
    pair = np.isin(groups, (0, 5))
    far = knn_log_speed(Z[~pair], lv[~pair], Z[pair], cfg.coarse_k)
    assert np.abs(far - lv[pair]).min() > 0.05
    # ... and the width: the RMS of the folds' reads, those pairs' errors in it
    assert sigma > np.sqrt(np.sum((far - lv[pair]) ** 2) / lv.size) - 1e-9


def test_the_coarse_speed_never_leaves_the_trained_speeds(fitted):  # noqa: F811
    """Windows far outside the training data (scaled 100x, so every band level moves):
    the ridge extrapolates, the neighbours stay within the trained speeds."""
    tracker, X = fitted.tracker, fitted.train.X
    lv = tracker.state.coarse_logv
    det = tracker.predict_details(X[:20] * 100.0)
    lc = np.log(det["coarse_speed_mps"])
    assert (lc >= lv.min() - 1e-9).all() and (lc <= lv.max() + 1e-9).all()
    ridge = copy.deepcopy(tracker)
    ridge.config = dataclasses.replace(ridge.config, coarse_k=0)
    lr = np.log(ridge.predict_details(X[:20] * 100.0)["coarse_speed_mps"])
    assert ((lr < lv.min()) | (lr > lv.max())).mean() > 0.5  # the check can fail


def test_agreeing_templates_keep_a_weak_peak(fitted):  # noqa: F811
    """With the coarse speed 3.5 sigma off and the second search's bar out of reach, a
    window's peak is weak; the asphalt and concrete templates (one tyre) put it at the
    same speed, so the agreement keeps it where, without it, the window falls back."""
    tracker, X = fitted.tracker, fitted.test.X
    right = tracker.predict_details(X)["speed_mps"]
    off = copy.deepcopy(tracker)
    _bias_coarse(off, 3.5 * off.state.speed_sigma[0])
    off.config = dataclasses.replace(off.config, research_accept=1e6)
    det = off.predict_details(X)
    same = np.abs(np.log(det["speed_mps"] / right)) < 0.002
    assert det["ood"].mean() <= 0.3 and same.mean() >= 0.65, (det["ood"].mean(), same.mean())
    off.config = dataclasses.replace(off.config, agree_tol=0.0)
    before = off.predict_details(X)
    assert before["ood"].mean() >= 0.6, before["ood"].mean()
    # the bar on the weaker match: out of reach, nothing is kept
    off.config = dataclasses.replace(off.config, agree_tol=0.005, agree_min=1e6)
    assert off.predict_details(X)["ood"].mean() >= 0.6
