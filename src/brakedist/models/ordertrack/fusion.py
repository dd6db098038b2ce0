"""``ordertrack+speed``: the order tracker's reading fused with a recorded speed channel.

Where a recording carries a vehicle speed (a CAN wheel-based speed, kept by
``brakedist import`` as data_entry.csv's ``measured_speed_mph``), a model may take it as a
second input. This one does, on top of :class:`~brakedist.models.ordertrack.OrderTracker`:

1. **Speed**: per surface, ``log v = w log v_track + (1 - w) log v_measured``: the tracker's
   speed read off the window and the measured speed, blended in log space. Each has its own
   constant scale error (the tracker's is pinned by the nominal column, the speed channel's
   by the ECU's rolling radius); a blend of the two is one constant factor, which step 2
   absorbs.
2. **Distance**: per surface, least squares ``d = a v + b v^2`` on the training sessions
   (one equation per session, at its windows' geometric mean blended speed).
3. **The weight** ``w`` of each surface is picked on a grid (0, 0.1, ..., 1) by the window
   MAE on the training sessions, using the tracker's *out-of-session* speeds there (what it
   reads on a session it did not learn from,
   ``TrackerFit.out_of_session_speed_mps``), never the in-sample ones, which would
   favour the tracker. ``w = 0`` is the measured speed alone (the ``measured_speed``
   reference row, with the surface read off the window instead of given).
4. **Flags**: a window the tracker marks ``ood`` (tones unlike the training ones) uses the
   measured speed alone.

The surface is the tracker's (from the window), so this model's inputs are the window and
the speed only. What it gains over the ``measured_speed`` reference row is what the
accelerometer adds over a speed sensor; the report shows both side by side.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from brakedist.errors import InputError, excerpt
from brakedist.models.ordertrack.speedsource import distance_fit

#: The weights tried for the tracker's speed (0: measured speed alone, 1: tracker alone).
WEIGHTS = tuple(np.round(np.linspace(0.0, 1.0, 11), 2).tolist())


@dataclass
class SpeedFusion:
    """Per-surface blend weight of the tracker's speed and a per-surface distance fit.

    Attributes:
        weight: surface -> ``w``, the tracker's share of the log speed.
        dist_coef: surface -> ``(a, b)`` of ``d = a v + b v^2`` (v in m/s, d in ft).
        train_mae_ft: surface -> {weight: training window MAE} (how ``w`` was picked).
    """

    weight: dict[str, float] = field(default_factory=dict)
    dist_coef: dict[str, tuple[float, float]] = field(default_factory=dict)
    train_mae_ft: dict[str, dict[str, float]] = field(default_factory=dict)

    def fit(
        self,
        tracker_speed_mps: np.ndarray,
        measured_speed_mps: np.ndarray,
        y: np.ndarray,
        groups: np.ndarray,
        surfaces: np.ndarray,
    ) -> SpeedFusion:
        """Pick each surface's weight and distance fit on training windows.

        Args:
            tracker_speed_mps: (N,) the tracker's out-of-session speed of each window, m/s.
            measured_speed_mps: (N,) the window's session's measured speed, m/s.
            y: (N,) braking distance of each window's session, ft.
            groups: (N,) session id of each window.
            surfaces: (N,) surface of each window (the training sessions' given surface).

        Raises:
            InputError: a speed that is not finite and positive, or a surface with fewer
                than two sessions.
        """
        vt, vm, y, groups, surfaces = _arrays(
            tracker_speed_mps, measured_speed_mps, y, groups, surfaces
        )
        for surface in sorted(set(surfaces.tolist())):
            m = surfaces == surface
            ids, inv = np.unique(groups[m], return_inverse=True)
            if ids.size < 2:
                raise InputError(f"ordertrack+speed needs two training sessions on {surface}")
            y_sess = np.bincount(inv, weights=y[m]) / np.bincount(inv)
            best = None
            maes = {}
            for w in WEIGHTS:
                lv = w * np.log(vt[m]) + (1 - w) * np.log(vm[m])
                v_sess = np.exp(np.bincount(inv, weights=lv) / np.bincount(inv))
                a, b = distance_fit(v_sess, y_sess)
                v = np.exp(lv)
                maes[f"{w:g}"] = mae = float(np.mean(np.abs(a * v + b * v * v - y[m])))
                if best is None or mae < best[0]:
                    best = (mae, w, (float(a), float(b)))
            _, self.weight[surface], self.dist_coef[surface] = best
            self.train_mae_ft[surface] = maes
        return self

    def predict(
        self,
        tracker_speed_mps: np.ndarray,
        measured_speed_mps: np.ndarray,
        surfaces: np.ndarray,
        ood: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """Distance and blended speed of each window.

        Args:
            tracker_speed_mps: (N,) the tracker's speed (``predict_details``'s ``speed_mps``).
            measured_speed_mps: (N,) the window's measured speed, m/s.
            surfaces: (N,) the tracker's surface of each window.
            ood: (N,) the tracker's ``ood`` flag; flagged windows use the measured speed only.

        Returns:
            ``distance_ft`` and ``speed_mps`` (the blend, on the blend's own constant scale).
        """
        if not self.weight:
            raise InputError("ordertrack+speed: predict before fit")
        vt, vm = _speeds(tracker_speed_mps, measured_speed_mps)
        surfaces = np.asarray(surfaces).astype(str)
        unknown = set(surfaces.tolist()) - set(self.weight)
        if unknown:
            raise InputError(f"ordertrack+speed: no fit for surface {sorted(unknown)[0]}")
        w = np.array([self.weight[s] for s in surfaces.tolist()], float)
        if ood is not None:
            w = np.where(np.asarray(ood, bool), 0.0, w)
        v = np.exp(w * np.log(vt) + (1 - w) * np.log(vm))
        a, b = np.array([self.dist_coef[s] for s in surfaces.tolist()], float).reshape(-1, 2).T
        return {"distance_ft": a * v + b * v * v, "speed_mps": v}

    def to_dict(self) -> dict:
        """JSON-ready state."""
        return {
            "weight": dict(self.weight),
            "dist_coef": {k: list(v) for k, v in self.dist_coef.items()},
            "train_mae_ft": self.train_mae_ft,
        }

    @classmethod
    def from_dict(cls, d: dict) -> SpeedFusion:
        """Inverse of :meth:`to_dict`, every field checked (type, range, finite).

        Raises:
            InputError: a malformed state: not an object, a weight outside [0, 1], a
                coefficient that is not a finite number (NaN or infinity in the file), a
                ``b`` that is not positive (distances falling with speed), surfaces of the
                weights and the fits that differ.
        """
        try:
            weight = {str(k): _real(v, "weight") for k, v in _items(d["weight"])}
            coef = {str(k): _coef(v) for k, v in _items(d["dist_coef"])}
            mae = {
                str(s): {str(w): _real(v, "train_mae_ft") for w, v in _items(m)}
                for s, m in _items(d.get("train_mae_ft", {}))
            }
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
            raise InputError(f"ordertrack+speed: malformed state ({excerpt(str(e), 80)})") from None
        if not weight or set(weight) != set(coef):
            raise InputError("ordertrack+speed: malformed state (weights and fits disagree)")
        if not all(0.0 <= w <= 1.0 for w in weight.values()):
            raise InputError("ordertrack+speed: malformed state (a weight outside [0, 1])")
        return cls(weight, coef, mae)


def _items(d) -> list:
    if not isinstance(d, dict):
        raise TypeError(f"expected an object, got {type(d).__name__}")
    return list(d.items())


def _real(v, what: str) -> float:
    """A finite JSON number (not a bool or a string; NaN and infinities refused)."""
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise ValueError(f"{what} {excerpt(str(v), 30)} is not a finite number")
    return float(v)


def _coef(v) -> tuple[float, float]:
    """``(a, b)`` of ``d = a v + b v^2``: finite, ``b > 0``."""
    if not isinstance(v, list | tuple) or len(v) != 2:
        raise ValueError("dist_coef must be [a, b]")
    a, b = _real(v[0], "dist_coef a"), _real(v[1], "dist_coef b")
    if not b > 0:
        raise ValueError(f"dist_coef b {b:g} is not positive")
    return a, b


def _speeds(vt, vm) -> tuple[np.ndarray, np.ndarray]:
    vt, vm = np.asarray(vt, float), np.asarray(vm, float)
    if vt.shape != vm.shape:
        raise InputError("ordertrack+speed: one measured speed per window is needed")
    for name, v in (("tracker", vt), ("measured", vm)):
        if not (np.isfinite(v).all() and (v > 0).all()):
            raise InputError(f"ordertrack+speed: a {name} speed is not finite and positive")
    return vt, vm


def _arrays(vt, vm, y, groups, surfaces):
    vt, vm = _speeds(vt, vm)
    y, groups = np.asarray(y, float), np.asarray(groups)
    surfaces = np.asarray(surfaces).astype(str)
    if not (len(y) == len(groups) == len(surfaces) == len(vt)):
        raise InputError("ordertrack+speed: inputs of different lengths")
    return vt, vm, y, groups, surfaces
