"""The order tracker's vehicle check: does the fitted tracker still fit this vehicle?

A tracker reads the speed from where the rolling tones sit, so it is fitted to one tyre.
Another tyre moves every tread tone by its pitch count's ratio (60 for 67 pitches: -11 %),
and within one window on asphalt a new tyre and a new speed look alike: the windows the
tracker does not flag read exactly that ratio off the true speed. On concrete, though, the
road-fixed tining and joints disagree with the moved tyre tones and most windows are
flagged ``ood``. So the share of ``ood`` windows over many windows of a vehicle tells a
changed tyre apart where a single window cannot: it is several times higher after a tyre
change than on the trained tyre or on fresh sessions of a clean car.

Where the share over at least ``vehicle_min_windows`` windows reaches ``vehicle_ood_share``
(0.25, between the two), the tracker is out of calibration for the vehicle: every window
falls back to the coarse speed (48 band levels an axis, which see where the tones sit only
coarsely) and is flagged ``vehicle``; the remedy is a refit on sessions of the vehicle as
it now is. It cannot see a change on a vehicle driven only on asphalt, nor judge fewer
windows than ``vehicle_min_windows``.

On a stream (:class:`VehicleMonitor`, which ``brakedist stream`` runs for a tracker) the
windows are not the data set's constant-speed spans but every hop of a drive: braking,
the stop, standing. Those are often ``ood`` on any tyre, so only *steady* hops count: the
window's mean longitudinal specific force (``ax``: deceleration and grade, seen through
the sensor's AC coupling) within :data:`STEADY_AX_G`, and its lateral and vertical
vibration (what the rolling road and tyre shake the body with) at least
:data:`ROLLING_FRACTION` of the training windows' median (standing, only the engine's idle
does).

docs/ordertrack.md ("Where it breaks") has the measurements these thresholds were set on
and checked against, car by car.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from brakedist.data.layout import PAPER_LENGTH
from brakedist.data.windows import build_windows, gather
from brakedist.errors import InputError

__all__ = [
    "VehicleMonitor",
    "apply_vehicle_check",
    "check_dataset",
    "rolling_level",
    "steady_windows",
    "vehicle_check",
]

#: A steady window's largest mean longitudinal specific force, g (0.2 m/s^2): the brake
#: shows at 0.2-0.5 g in the simulated windows' means as it comes on; a cruise reads below
#: 0.01 g. An assumption set from those figures; ``ax`` is longitudinal (the contract's).
STEADY_AX_G = 0.02
#: A steady window's smallest lateral-and-vertical vibration, as a fraction of the median
#: of the tracker's training windows' (standing after a simulated stop: 0.25-0.35 of its cruise).
ROLLING_FRACTION = 0.5


def rolling_level(X: np.ndarray) -> np.ndarray:
    """Each window's lateral-and-vertical vibration, g rms: ``hypot(std ay, std az)``.

    Args:
        X: (N, 3, L) windows in g.
    """
    X = np.asarray(X)
    return np.hypot(X[:, 1].std(-1), X[:, 2].std(-1))


def steady_windows(X: np.ndarray, rolling_floor_g: float | None) -> np.ndarray:
    """(N,) True where a window is of steady driving: neither braking nor standing.

    Args:
        X: (N, 3, L) windows in g.
        rolling_floor_g: the tracker's ``rolling_floor_g`` (None for a file from before it:
            then only the longitudinal test applies).
    """
    X = np.asarray(X)
    steady = np.abs(X[:, 0].mean(-1)) <= STEADY_AX_G
    if rolling_floor_g is not None:
        steady &= rolling_level(X) >= rolling_floor_g
    return steady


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
    det = tracker.predict_details(gather(ds, table, tracker.context_samples))
    surf = ds.surfaces[table.session]
    verdict = vehicle_check(det["ood"], tracker.config)
    verdict["sessions"] = int(ds.n_sessions)
    verdict["by_surface"] = {str(s): float(det["ood"][surf == s].mean()) for s in np.unique(surf)}
    return verdict


class VehicleMonitor:
    """The vehicle check on a stream: the ``ood`` share of the last steady hops.

    Hops overlap (a stream predicts every ``hop`` samples on windows of ``L``), so the
    check runs over the hops of the same span of driving as ``vehicle_min_windows``
    windows that do not overlap: ``ceil(vehicle_min_windows * L / hop)`` of them, the most
    recent (a tyre changed mid-stream is seen once that many steady hops have passed on it).

    Args:
        cfg: the tracker's ``OrderTrackConfig``.
        rolling_floor_g: the tracker's ``state.rolling_floor_g`` (a level or its
            one-element array; None, in a file from before it: the longitudinal test only).
        window_length: ``L``, samples.
        hop: samples between the stream's predictions.
    """

    def __init__(self, cfg, rolling_floor_g: float | None, window_length: int, hop: int):
        self.cfg = cfg
        floor = None if rolling_floor_g is None else np.asarray(rolling_floor_g, float)
        self.rolling_floor_g = None if floor is None else float(floor.reshape(-1)[0])
        self.hops = int(np.ceil(cfg.vehicle_min_windows * window_length / max(1, hop)))
        self._ood: deque[bool] = deque(maxlen=self.hops)
        self._n_ood = 0  # ood hops in the deque: a running count, not a sum per hop

    def update(self, X: np.ndarray, ood: np.ndarray) -> np.ndarray:
        """Count windows in stream order; per window, True where the check says refit.

        Args:
            X: (N, 3, L) the windows, oldest first.
            ood: (N,) the tracker's ``ood`` flags of them.
        """
        steady = steady_windows(X, self.rolling_floor_g)
        refit = np.zeros(len(steady), bool)
        for i, (s, o) in enumerate(
            zip(steady.tolist(), np.asarray(ood, bool).tolist(), strict=True)
        ):
            if s:
                if len(self._ood) == self._ood.maxlen:
                    self._n_ood -= self._ood[0]  # the oldest, which append drops
                self._ood.append(o)
                self._n_ood += o
            refit[i] = bool(self.verdict()["refit"])
        return refit

    def verdict(self) -> dict:
        """``{"hops", "ood_share", "refit"}`` over the steady hops counted so far (``refit``
        None until there are enough)."""
        n = len(self._ood)
        share = self._n_ood / n if n else None
        full = n >= self.hops
        return {
            "hops": n,
            "ood_share": None if share is None else round(share, 4),
            "refit": bool(share >= self.cfg.vehicle_ood_share) if full else None,
        }
