"""Calibrated intervals: split conformal on held-out sessions, Mondrian by surface.

The score is a window's absolute error ``|prediction - label|`` in ft. Windows of one
session share its label and overlap by half, so they are not exchangeable with each other;
sessions are. Each session therefore counts once: its windows' errors form one empirical
CDF ``F_s``, the calibration CDF is their average ``F(t) = mean_s F_s(t)`` ("CDF pooling"
of Dunn, Wasserman & Ramdas, *Distribution-free prediction sets for two-layer hierarchical
models*, JASA 2023), and the level-``1 - a`` half-width is the smallest ``t`` with
``F(t) >= (1 - a)(n + 1) / n`` over the ``n`` calibration sessions: split conformal's
correction with sessions as the unit. The interval ``[pred - q, pred + q]`` then covers a
window of a new session of that surface about ``1 - a`` of the time. CDF pooling's
coverage is asymptotic (the paper proves a finite-sample guarantee only for repeated
subsampling, at wider intervals); the finite-sample behaviour is what
``benchmarks/check_intervals.py`` measures on fresh sessions. A
session's median or max error would instead calibrate the session's summary (the median
under-covers single windows, the max over-covers them), and one random window per session
throws most windows away. Where ``(1 - a)(n + 1) > n`` no finite ``q`` exists and the
interval is withheld (``null``): at 95 % that takes 19 sessions of a surface.

Mondrian: one set of half-widths per surface (friction, and with it the scatter, differs by
surface). At prediction time the surface is known only if the user gives it (``--surface``);
otherwise the wider of the surfaces' half-widths is used, which covers whichever surface it
is.

crepes and MAPIE were considered: both take one score per calibration object and neither
weights objects, so they fit only the one-window-per-session variant; the pooled CDF is
the ten lines of :func:`session_quantile`, so it is written here.

The planner should use the **upper** bound: braking distance is a one-sided risk.

Statistics only (numpy): what a deployed prediction does with its flags (withhold, widen)
is :mod:`brakedist.deploy.intervals`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from brakedist.errors import InputError, excerpt

#: Nominal coverage levels, and their keys in JSON ("80", "90", "95").
LEVELS: tuple[float, ...] = (0.80, 0.90, 0.95)
#: Format tag of RUN/calibration.json (bumped when a reader could misread an older file).
FORMAT = "brakedist-calibration-1"


def level_key(level: float) -> str:
    """JSON key of a level: 0.9 -> "90"."""
    return f"{round(level * 100):d}"


def session_quantile(abs_err: np.ndarray, session: np.ndarray, level: float) -> float:
    """Split-conformal half-width with each session weighted once (pooled per-session CDF).

    Args:
        abs_err: (N,) absolute errors of calibration windows, ft.
        session: (N,) session id of each window.
        level: nominal coverage, e.g. 0.9.

    Returns:
        The half-width in ft, or ``inf`` when there are too few sessions for the level.
    """
    e = np.asarray(abs_err, float)
    ids, inv = np.unique(np.asarray(session), return_inverse=True)
    n = ids.size
    if n == 0:
        return float("inf")
    target = level * (n + 1) / n  # the finite-sample correction, sessions as the unit
    if target > 1.0 + 1e-12:
        return float("inf")
    w = 1.0 / (n * np.bincount(inv, minlength=n)[inv])  # each session's windows sum to 1/n
    order = np.argsort(e, kind="stable")
    cdf = np.cumsum(w[order])
    i = int(np.searchsorted(cdf, min(target, 1.0) - 1e-12))
    return float(e[order][min(i, e.size - 1)])


@dataclass(frozen=True)
class Calibration:
    """What ``RUN/calibration.json`` holds (see :meth:`to_dict` for the JSON).

    Attributes:
        half_width_ft: surface -> level key -> half-width (inf: withheld).
        n_sessions: surface -> calibration sessions.
        label_range_ft: (min, max) of the training labels.
        ood: the spectral reference of the input guards (a JSON dict).
        full_scale_g: the sensor's range (samples at it are clipped).
        meta: provenance: model, data sets, sessions, rules.
    """

    half_width_ft: dict[str, dict[str, float]]
    n_sessions: dict[str, int]
    label_range_ft: tuple[float, float]
    ood: dict = field(default_factory=dict)
    full_scale_g: float = 500.0
    meta: dict = field(default_factory=dict)

    @property
    def surfaces(self) -> list[str]:
        """Calibrated surfaces, sorted."""
        return sorted(self.half_width_ft)

    def half_widths(self, surface: str | None) -> dict[str, float]:
        """Half-width per level for a surface; the widest over surfaces when None.

        Args:
            surface: the surface, or None when unknown.

        Raises:
            InputError: a surface the calibration has not seen.
        """
        if surface is None:
            return {
                level_key(lv): max(self.half_width_ft[s][level_key(lv)] for s in self.surfaces)
                for lv in LEVELS
            }
        if surface not in self.half_width_ft:
            raise InputError(
                f"surface {surface!r} is not calibrated; choose one of {', '.join(self.surfaces)}"
            )
        return dict(self.half_width_ft[surface])

    def to_dict(self) -> dict:
        """JSON-ready (a withheld level is ``null``)."""

        def fin(v: float) -> float | None:
            return round(float(v), 4) if np.isfinite(v) else None

        return {
            "format": FORMAT,
            "levels": [level_key(lv) for lv in LEVELS],
            "half_width_ft": {
                s: {k: fin(v) for k, v in d.items()} for s, d in self.half_width_ft.items()
            },
            "n_sessions": dict(self.n_sessions),
            "label_range_ft": [float(v) for v in self.label_range_ft],
            "full_scale_g": float(self.full_scale_g),
            "ood": self.ood,
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Calibration:
        """Inverse of :meth:`to_dict`, every field checked (type, range, shape).

        Args:
            d: the JSON object.

        Raises:
            InputError: not a calibration of this format, or a field of the wrong type, a
                non-finite or negative half-width (an inverted interval), a label range
                with its ends swapped, a sensor range that is not positive, or a spectral
                reference that does not fit its own bands.
        """
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise InputError(f"not a {FORMAT} calibration")
        try:
            return cls._checked(d)
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as err:
            raise InputError(f"bad calibration record ({type(err).__name__}: {err})") from None

    @classmethod
    def _checked(cls, d: dict) -> Calibration:
        hw_in, ns_in = d["half_width_ft"], d["n_sessions"]
        if not isinstance(hw_in, dict) or not hw_in or not isinstance(ns_in, dict):
            raise TypeError("half_width_ft and n_sessions must be objects, one key a surface")
        hw = {
            str(s): {level_key(lv): _half_width(v, s, lv) for lv in LEVELS}
            for s, v in hw_in.items()
        }
        ns = {str(k): _count(v, f"n_sessions {k}") for k, v in ns_in.items()}
        lr = d["label_range_ft"]
        if not isinstance(lr, list) or len(lr) != 2:
            raise ValueError("label_range_ft must be [min, max]")
        lo, hi = (finite_real(v, "label_range_ft") for v in lr)
        if not lo <= hi:
            raise ValueError(f"label_range_ft [{lo:g}, {hi:g}] has its ends swapped")
        fsg = finite_real(d.get("full_scale_g", 500.0), "full_scale_g")
        if not fsg > 0:
            raise ValueError(f"full_scale_g {fsg:g} is not positive")
        ood = d.get("ood") or {}
        if not isinstance(ood, dict):
            raise TypeError("ood must be an object")
        meta = d.get("meta") or {}
        if not isinstance(meta, dict):
            raise TypeError("meta must be an object")
        return cls(hw, ns, (lo, hi), dict(ood), fsg, dict(meta))

    def check_model(self, sample_rate: float, window_length: int) -> None:
        """Refuse a spectral reference made for another model's windows.

        Args:
            sample_rate: the model's rate, Hz.
            window_length: the model's window, samples.

        Raises:
            InputError: the reference's sample rate or window length differs from the
                model's.
        """
        if self.ood.get("reference_db") is None:
            return
        rate, length = self.ood["sample_rate"], self.ood.get("window_length", window_length)
        if abs(rate - sample_rate) > 1e-6 * sample_rate or length != window_length:
            raise InputError(
                f"calibration's spectral reference is for windows of {length} samples at "
                f"{rate:g} Hz, the model's are {window_length} at {sample_rate:g} Hz: "
                "calibrate this model again"
            )


def finite_real(v, what: str) -> float:
    """A finite number from JSON (not a bool, a string or NaN)."""
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{what} {excerpt(str(v), 30)} is not a finite number")
    return float(v)


def _count(v, what: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ValueError(f"{what} {excerpt(str(v), 30)} is not a count")
    return v


def _half_width(levels, surface, level: float) -> float:
    """One half-width: ``null`` (withheld: inf) or a finite number >= 0."""
    if not isinstance(levels, dict):
        raise TypeError(f"half_width_ft {excerpt(str(surface), 30)} must be an object")
    v = levels.get(level_key(level))
    if v is None:
        return float("inf")
    q = finite_real(v, f"half-width {level_key(level)} %")
    if q < 0:
        raise ValueError(f"half-width {level_key(level)} % of {q:g} ft is negative")
    return q


def fit_calibration(
    abs_err: np.ndarray,
    session: np.ndarray,
    surface: Sequence[str],
    label_range_ft: tuple[float, float],
    *,
    ood: dict | None = None,
    full_scale_g: float = 500.0,
    meta: dict | None = None,
) -> Calibration:
    """Half-widths per surface and level from calibration windows.

    Args:
        abs_err: (N,) absolute errors of calibration windows, ft.
        session: (N,) session id per window.
        surface: (N,) surface per window.
        label_range_ft: training labels' (min, max).
        ood: the spectral reference (``data.guards.fit_reference``).
        full_scale_g: the sensor's range.
        meta: provenance.

    Returns:
        The calibration.
    """
    surface = np.asarray(surface)
    session = np.asarray(session)
    hw, ns = {}, {}
    for s in sorted(set(surface.tolist())):
        m = surface == s
        hw[s] = {level_key(lv): session_quantile(abs_err[m], session[m], lv) for lv in LEVELS}
        ns[s] = int(np.unique(session[m]).size)
    return Calibration(hw, ns, label_range_ft, ood or {}, full_scale_g, meta or {})


def interval_columns(
    pred: np.ndarray, surface: Sequence[str], cal: Calibration
) -> dict[str, np.ndarray]:
    """Interval columns for predictions.csv (Mondrian by each window's known surface).

    Args:
        pred: (N,) predictions, ft.
        surface: (N,) surface per window (a surface the calibration lacks: the widest).
        cal: the calibration.

    Returns:
        ``lo80_ft``, ``hi80_ft``, ... each (N,) (NaN where withheld).
    """
    pred = np.asarray(pred, float)
    surface = np.asarray(surface)
    out = {}
    for lv in LEVELS:
        k = level_key(lv)
        h = np.array(
            [cal.half_widths(s if s in cal.half_width_ft else None)[k] for s in surface.tolist()]
        ).reshape(pred.shape)
        h = np.where(np.isfinite(h), h, np.nan)
        out[f"lo{k}_ft"] = pred - h
        out[f"hi{k}_ft"] = pred + h
    return out


def coverage(
    pred: np.ndarray,
    label: np.ndarray,
    session: np.ndarray,
    surface: Sequence[str],
    cal: Calibration,
    *,
    surface_known: bool = True,
) -> dict:
    """Coverage and mean width per surface and level, each session weighted once.

    Args:
        pred: (N,) predictions, ft.
        label: (N,) labels, ft.
        session: (N,) session id per window.
        surface: (N,) surface per window.
        cal: the calibration.
        surface_known: intervals of each window's own surface (True) or, as at prediction
            time without ``--surface``, the widest of the calibrated surfaces (False).

    Returns:
        ``{surface: {level: {"coverage", "coverage_windows", "mean_width_ft",
        "upper_excess_ft", "n_sessions", "n_windows"}}}``; coverage is the mean over sessions
        of each session's share of covered windows, ``coverage_windows`` the plain share.
    """
    pred = np.asarray(pred, float)
    label = np.asarray(label, float)
    session = np.asarray(session)
    surface = np.asarray(surface)
    cols = interval_columns(pred, surface if surface_known else [""] * pred.size, cal)
    out: dict = {}
    for s in sorted(set(surface.tolist())):
        m = surface == s
        ids, inv = np.unique(session[m], return_inverse=True)
        out[s] = {}
        for lv in LEVELS:
            k = level_key(lv)
            lo, hi = cols[f"lo{k}_ft"][m], cols[f"hi{k}_ft"][m]
            if not np.isfinite(lo).all():
                out[s][k] = None
                continue
            hit = (label[m] >= lo) & (label[m] <= hi)
            per = np.bincount(inv, weights=hit) / np.bincount(inv)
            out[s][k] = {
                "coverage": float(per.mean()),
                "coverage_windows": float(hit.mean()),
                "mean_width_ft": float(np.mean(hi - lo)),
                "upper_excess_ft": float(np.mean(hi - label[m])),
                "n_sessions": int(ids.size),
                "n_windows": int(m.sum()),
            }
    return out
