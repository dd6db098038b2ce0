"""aeon's MiniRocketRegressor, the peer row: fitted on the same training windows as ours."""

from __future__ import annotations

import numpy as np

from brakedist.data.dataset import Dataset
from brakedist.data.windows import gather, labels_for
from brakedist.pool import default_workers


def fit_peer(ds: Dataset, split, seed: int):
    """aeon's MiniRocketRegressor fitted on the same training windows (None without aeon)."""
    return fit_peer_on(gather(ds, split.train), labels_for(ds, split.train), seed)


def fit_peer_on(x: np.ndarray, y: np.ndarray, seed: int):
    """aeon's MiniRocketRegressor fitted on windows ``x`` (N, 3, L) and labels ``y`` (None
    without aeon)."""
    try:
        # aeon (numba) loads in seconds: only when the peer row runs.
        from aeon.regression.convolution_based import MiniRocketRegressor
    except ImportError:
        return None
    # Its transform runs each kernel's features on its own thread (numba): the predictions
    # are bit for bit those of one thread, in about half the time on 2 cores.
    model = MiniRocketRegressor(random_state=seed, n_jobs=default_workers())
    model.fit(np.asarray(x, np.float64), y)
    return model


def peer_predict(model, x: np.ndarray) -> np.ndarray:
    return np.asarray(model.predict(np.asarray(x, np.float64)), dtype=float)
