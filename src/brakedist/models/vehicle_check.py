"""The order tracker's vehicle check: does the fitted tracker still fit this vehicle?

A tracker reads the speed from where the rolling tones sit, so it is fitted to one tyre.
Another tyre moves every tread tone by its pitch count's ratio (60 for 67 pitches: -11 %),
and within one window on asphalt a new tyre and a new speed look alike: the windows the
tracker does not flag read exactly that ratio off the true speed
(``benchmarks/check_tyre_change.py``). On concrete, though, the road-fixed tining and joints
disagree with the moved tyre tones and most windows are flagged ``ood``. So the share of
``ood`` windows over many windows of a vehicle tells a changed tyre apart where a single
window cannot:

- tuning cars 0, 3, 8 (``benchmarks/results/tyre_change.json``, both surfaces pooled): 41-54 %
  after a tyre change (60 or 75 pitches, radius 0.34 m), 4-5 % on the trained tyre;
- fresh sets of clean cars (``check_many_cars.py``, cars 11-48): windows flagged or on a
  fallback surface at most 15 % in every stored run (car 37, whose fresh sessions sit below
  its trained speeds: 14 %).

Where the share over at least ``vehicle_min_windows`` windows reaches ``vehicle_ood_share``
(0.25, between the two), the tracker is out of calibration for the vehicle: every window
falls back to the coarse speed (48 band levels an axis, which see where the tones sit only
coarsely; on the tuning cars below the nominal-speed table after every tyre change) and is flagged
``vehicle``; the remedy is a refit on sessions of the vehicle as it now is.

Checked on cars no choice was made on (49-51, ``tyre_change_new_cars.json``): all nine tyre
changes caught (47-67 %), none of the trained tyres (3-11 %). It cannot see a change on a
vehicle driven only on asphalt (5-42 % flagged there after a tyre change, up to 21 % on a
trained tyre), nor judge fewer windows than ``vehicle_min_windows``.
"""

from __future__ import annotations

import numpy as np

from brakedist.data.contract import PAPER_LENGTH
from brakedist.data.windows import build_windows, gather
from brakedist.errors import InputError

__all__ = ["apply_vehicle_check", "check_dataset", "vehicle_check"]


def vehicle_check(ood: np.ndarray, cfg) -> dict:
    """The vehicle check's verdict on a vehicle's windows.

    Args:
        ood: (N,) the tracker's ``ood`` flags of the vehicle's windows (any order; every
            window counts once: pass non-overlapping windows, or the share is of hops).
        cfg: the tracker's ``OrderTrackConfig``.

    Returns:
        ``{"windows", "ood_share", "threshold", "min_windows", "refit"}``: ``refit`` is True
        where the share reaches the threshold over enough windows, None where there are too
        few windows to say.
    """
    ood = np.asarray(ood, bool)
    share = float(ood.mean()) if ood.size else None
    enough = ood.size >= cfg.vehicle_min_windows
    return {
        "windows": int(ood.size),
        "ood_share": share,
        "threshold": float(cfg.vehicle_ood_share),
        "min_windows": int(cfg.vehicle_min_windows),
        "refit": bool(share >= cfg.vehicle_ood_share) if enough else None,
    }


def apply_vehicle_check(det: dict, cfg) -> tuple[dict, dict]:
    """``predict_details`` of a vehicle's windows, with the vehicle check applied.

    Args:
        det: :meth:`OrderTracker.predict_details` of all the vehicle's windows.
        cfg: the tracker's ``OrderTrackConfig``.

    Returns:
        ``(det, verdict)``: where the verdict says refit, a copy of ``det`` with every window
        on the coarse speed and distance, ``fallback`` all True; else ``det`` itself. Either
        way ``det["vehicle"]`` is the (N,) flag of the windows the check moved.
    """
    verdict = vehicle_check(det["ood"], cfg)
    n = len(det["ood"])
    if not verdict["refit"]:
        return {**det, "vehicle": np.zeros(n, bool)}, verdict
    out = {
        **det,
        "distance_ft": np.asarray(det["coarse_distance_ft"]).copy(),
        "speed_mps": np.asarray(det["coarse_speed_mps"]).copy(),
        "fallback": np.ones(n, bool),
        "vehicle": ~np.asarray(det["fallback"], bool),
    }
    return out, verdict


def check_dataset(tracker, ds) -> dict:
    """The vehicle check on every session of a data set (one vehicle's recordings).

    Args:
        tracker: a fitted :class:`brakedist.models.ordertrack.OrderTracker`.
        ds: the vehicle's sessions (:func:`brakedist.data.load_dataset`); labels unused.

    Returns:
        :func:`vehicle_check`'s verdict over the sessions' non-overlapping windows, with
        ``sessions`` and ``by_surface`` (each nominal surface's ood share: a tyre change
        shows most on concrete).

    Raises:
        InputError: the data set's sample rate is not the tracker's.
    """
    if abs(ds.sample_rate - tracker.sample_rate) > 1e-6 * tracker.sample_rate:
        raise InputError(
            f"the data set is sampled at {ds.sample_rate:g} Hz, the tracker at "
            f"{tracker.sample_rate:g} Hz",
            file=ds.root,
        )
    table = build_windows(ds, range(ds.n_sessions), PAPER_LENGTH, hop=PAPER_LENGTH)
    det = tracker.predict_details(gather(ds, table))
    surf = ds.surfaces[table.session]
    verdict = vehicle_check(det["ood"], tracker.config)
    verdict["sessions"] = int(ds.n_sessions)
    verdict["by_surface"] = {str(s): float(det["ood"][surf == s].mean()) for s in np.unique(surf)}
    return verdict
