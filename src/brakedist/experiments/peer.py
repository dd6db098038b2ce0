"""aeon's MiniRocketRegressor, the peer row: fitted on the same training windows as ours."""

from __future__ import annotations

import numpy as np

from brakedist.data.dataset import Dataset
from brakedist.data.windows import gather, labels_for


def fit_peer(ds: Dataset, split, seed: int):
    """aeon's MiniRocketRegressor fitted on the same training windows (None without aeon)."""
    try:
        # aeon (numba) loads in seconds: only when the peer row runs.
        from aeon.regression.convolution_based import MiniRocketRegressor
    except ImportError:
        return None
    model = MiniRocketRegressor(random_state=seed, n_jobs=1)
    model.fit(gather(ds, split.train).astype(np.float64), labels_for(ds, split.train))
    return model


def peer_predict(model, x: np.ndarray) -> np.ndarray:
    return np.asarray(model.predict(np.asarray(x, np.float64)), dtype=float)
