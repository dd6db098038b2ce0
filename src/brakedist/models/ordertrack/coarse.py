"""The order tracker's coarse speed: a window's log speed from its band levels, no search.

The coarse speed centres the fine search (``match``), and it is what a window
falls back to where the template match is not trusted. Two estimators:

- **nearest neighbours** (``OrderTrackConfig.coarse_k > 0``, the default): the
  distance-weighted mean log speed of the ``coarse_k`` training windows nearest in
  standardised band levels. It cannot leave the trained speeds, which is what a fallback
  needs at their edges, where the ridge below extrapolates the band levels of another gear
  or of a surface it did not recognise (docs/ordertrack.md has the measurements).
- **ridge regression** of the log speed on the band levels (``coarse_k = 0``; what a
  version-2 model file that lacks the setting predicts with).

Both are judged out of session. The spread ``sigma`` of reads from models fitted without
each of 5 groups of sessions sets the width of the fine search (``nsig`` and the second
search's settings were chosen with it). What the fallback to the coarse speed is judged on
(``speedsource``), and what centres the folds' own fine search, is each training window's
coarse speed as a fresh session meets it: for the neighbours, read from every other session
(a lookup needs no refit, so this costs what the folds do); for the ridge, the folds' read.
The folds cost the neighbours what a fresh session never loses: on few sessions a fold can
hold every session of a speed (the robustness table's car 0, 12 sessions a surface: both
concrete sessions at 25 mph in one fold), which no neighbour then reaches, so the folds'
read erred about twice as much as a fresh session's (the context tracker at 500 Hz: 0.099
log RMS against 0.057 from every other session), and the fine speed was kept on surfaces
where the coarse speed prediction uses was the better one.
"""

from __future__ import annotations

import numpy as np

from brakedist.models.ordertrack.state import TrackerState


def knn_log_speed(Z: np.ndarray, lv: np.ndarray, Q: np.ndarray, k: int) -> np.ndarray:
    """Distance-weighted mean of ``lv`` over the ``k`` rows of ``Z`` nearest each query.

    Args:
        Z: (N, F) standardised training features.
        lv: (N,) their log speeds.
        Q: (M, F) standardised query features.
        k: neighbours (at most N are used).

    Returns:
        (M,) log speeds.
    """
    Z, Q = np.asarray(Z, np.float64), np.asarray(Q, np.float64)
    k = max(1, min(int(k), len(Z)))
    zz = (Z * Z).sum(1)
    out = np.empty(len(Q))
    for s in range(0, len(Q), 256):  # bounded memory: 256 x N distances at a time
        q = Q[s : s + 256]
        d2 = np.maximum((q * q).sum(1)[:, None] + zz[None, :] - 2.0 * q @ Z.T, 0.0)
        idx = np.argpartition(d2, k - 1, axis=1)[:, :k]
        w = 1.0 / np.maximum(np.sqrt(np.take_along_axis(d2, idx, 1)), 1e-9)
        out[s : s + 256] = (w * lv[idx]).sum(1) / w.sum(1)
    return out


def fit_coarse(feats, lv, groups, cfg, mean, scale):
    """Fit the coarse speed on training windows.

    Args:
        feats: (N, F) band levels of the training windows.
        lv: (N,) each window's session log speed (the tracker's estimate), m/s.
        groups: (N,) session ids (the out-of-session folds keep a session together).
        cfg: the tracker's ``OrderTrackConfig``.
        mean: (F,) feature means.
        scale: (F,) their standard deviations.

    Returns:
        ``(cvp, sigma, arrays)``: out-of-session log speeds of the training windows (the
        neighbours': from every other session), the folds' RMS error (the fine search's
        width), and the arrays prediction needs (:func:`coarse_log_speed`), by their fields'
        names in the tracker's state.
    """
    # scikit-learn fits only: prediction (coarse_log_speed) needs NumPy alone, so the
    # torch-free runtime serves a tracker without it.
    from sklearn.linear_model import RidgeCV
    from sklearn.model_selection import GroupKFold, cross_val_predict
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    folds = GroupKFold(min(5, np.unique(groups).size))
    ridge = make_pipeline(StandardScaler(), RidgeCV(alphas=np.logspace(-2, 4, 13)))
    if cfg.coarse_k > 0:
        Z = (feats - mean) / scale
        folded = np.empty(len(lv))
        for tr, te in folds.split(Z, lv, groups):
            folded[te] = knn_log_speed(Z[tr], lv[tr], Z[te], cfg.coarse_k)
        cvp = np.empty(len(lv))
        for g in np.unique(groups):  # each session from all the others (module docstring)
            te = groups == g
            cvp[te] = knn_log_speed(Z[~te], lv[~te], Z[te], cfg.coarse_k)
    else:
        folded = cvp = cross_val_predict(ridge, feats, lv, groups=groups, cv=folds)
    ridge.fit(feats, lv)  # kept either way: the state's linear coarse speed
    rs, rr = ridge[0], ridge[1]
    arrays = {
        "speed_coef": (rr.coef_ / rs.scale_).astype(float),
        "speed_intercept": np.array([rr.intercept_ - rr.coef_ @ (rs.mean_ / rs.scale_)]),
    }
    if cfg.coarse_k > 0:
        arrays["coarse_feats"] = Z.astype(np.float32)
        arrays["coarse_logv"] = np.asarray(lv, float)
    return cvp, float(np.sqrt(np.mean((folded - lv) ** 2))), arrays


def coarse_log_speed(st: TrackerState, feats: np.ndarray, cfg) -> np.ndarray:
    """The coarse log speed (m/s) of windows from their band levels.

    Args:
        st: the fitted tracker's state.
        feats: (N, F) band levels.
        cfg: its ``OrderTrackConfig``.
    """
    if cfg.coarse_k > 0:
        Q = (feats - st.feat_mean) / st.feat_scale
        return knn_log_speed(st.coarse_feats, st.coarse_logv, Q, cfg.coarse_k)
    return feats @ st.speed_coef + st.speed_intercept[0]
