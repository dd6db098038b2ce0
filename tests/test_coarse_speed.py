"""The order tracker's coarse speed (``models.ordertrack.coarse``) and the templates' agreement
(``models.ordertrack.match._agree``), on the synthetic car of ``test_ordertrack``."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from brakedist.models.ordertrack.coarse import knn_log_speed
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
