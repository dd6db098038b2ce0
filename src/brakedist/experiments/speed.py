"""The tracker's speed read off the windows, scored against truth.csv, and its fusion with a
measured speed: what the fresh, session and robustness rows report about speed.
"""

from __future__ import annotations

import numpy as np

from brakedist.data.dataset import Dataset
from brakedist.data.windows import WindowTable
from brakedist.models.ordertrack import OrderTracker
from brakedist.units import MPH


def fusion_predict(tracker: OrderTracker, ds: Dataset, table: WindowTable, det: dict):
    """``ordertrack+speed``'s distances on a set's windows; None where the tracker has no
    fusion (fitted without a speed channel) or the set has no speed channel.

    Args:
        tracker: the fitted tracker (its ``speed_fusion``).
        ds: the data set of the windows.
        table: its windows.
        det: the tracker's ``predict_details`` on those windows.
    """
    vm = ds.measured_speeds_mph[table.session]
    if tracker.speed_fusion is None or not np.isfinite(vm).all():
        return None
    return tracker.fused_distance(det, vm)


def true_speeds(ds: Dataset, table: WindowTable) -> np.ndarray | None:
    """Each window's exact speed from truth.csv (m/s), for scoring only; None without it."""
    if not ds.truth:
        return None
    return np.array([ds.truth[ds.entries[s].file].speed_mps for s in table.session])


def speed_rmse_mph(ds: Dataset, table: WindowTable, speed_mps: np.ndarray) -> float | None:
    """RMSE of a speed estimate against truth.csv, mph (None without truth)."""
    vt = true_speeds(ds, table)
    if vt is None or len(vt) == 0:
        return None
    return float(np.sqrt(np.mean((np.asarray(speed_mps) - vt) ** 2)) / MPH)


def speed_scale(
    ds: Dataset, table: WindowTable, speed_mps: np.ndarray, trusted: np.ndarray | None = None
) -> dict | None:
    """A speed estimate's common scale error and what is left after it, against truth.csv.

    Args:
        ds: the data set of the windows.
        table: its windows.
        speed_mps: (N,) the estimate, m/s.
        trusted: (N,) True where the estimate is the tracker's fine speed (not its
            ``fallback``): the common factor is the one the nominal column pinned, and a
            window on the coarse speed does not carry it; None: every window.

    Returns:
        ``speed_scale_error_pct``: 100 x the mean log ratio of estimate to truth over the
        trusted windows (a common factor, as the nominal column's pin leaves it);
        ``speed_rmse_rescaled_mph``: the RMSE over every window once that factor is divided
        out. None without truth (or with no trusted window).
    """
    vt = true_speeds(ds, table)
    if vt is None or len(vt) == 0:
        return None
    lr = np.log(np.asarray(speed_mps, float) / vt)
    keep = np.ones(len(lr), bool) if trusted is None else np.asarray(trusted, bool)
    if not keep.any():
        return None
    common = lr[keep].mean()
    rescaled = np.asarray(speed_mps, float) * np.exp(-common)
    return {
        "speed_scale_error_pct": float(100 * common),
        "speed_rmse_rescaled_mph": float(np.sqrt(np.mean((rescaled - vt) ** 2)) / MPH),
    }
