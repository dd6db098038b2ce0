"""Bootstrap intervals over sessions (windows of one session are correlated; sessions are not)."""

from __future__ import annotations

import numpy as np


def bootstrap(
    abs_err: np.ndarray,
    oracle_err: np.ndarray | None,
    session: np.ndarray,
    n_boot: int = 2000,
    seed: int = 0,
) -> dict[str, float | list[float] | None]:
    """MAE and its ratio to the oracle with 95 % intervals, resampling sessions.

    Args:
        abs_err: (F, N) absolute errors of F fold models on the same N windows (or (N,)).
        oracle_err: (N,) the oracle's absolute errors on the same windows, or None.
        session: (N,) session id of each window.
        n_boot: bootstrap draws.
        seed: bootstrap seed.

    Returns:
        ``mae_ft``, ``mae_ci`` [lo, hi], ``ratio_to_oracle``, ``ratio_ci`` (None without an
        oracle). The MAE is over the fold models and windows, as the point estimate.
    """
    e = np.atleast_2d(np.asarray(abs_err, float)).mean(0)  # mean over the fold models
    ids, inv = np.unique(session, return_inverse=True)
    n = np.bincount(inv, minlength=ids.size).astype(float)
    se = np.bincount(inv, weights=e, minlength=ids.size)
    so = None if oracle_err is None else np.bincount(inv, weights=oracle_err, minlength=ids.size)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, ids.size, size=(n_boot, ids.size))
    nb = n[idx].sum(1)
    mae_b = se[idx].sum(1) / nb
    out: dict[str, float | list[float] | None] = {
        "mae_ft": float(e.mean()),
        "mae_ci": [float(v) for v in np.percentile(mae_b, [2.5, 97.5])],
        "ratio_to_oracle": None,
        "ratio_ci": None,
    }
    if so is not None:
        out["ratio_to_oracle"] = float(e.mean() / oracle_err.mean())
        out["ratio_ci"] = [
            float(v) for v in np.percentile(mae_b / (so[idx].sum(1) / nb), [2.5, 97.5])
        ]
    return out
