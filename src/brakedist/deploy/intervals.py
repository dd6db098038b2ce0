"""A deployed prediction's intervals: the calibrated half-widths under the window's flags.

The half-widths come from :mod:`brakedist.stats.conformal`; what this module adds is the
deployment rule: a window that is not like the calibration sessions gets no interval, one
that was resampled or extrapolates gets a wider one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from brakedist.data import guards
from brakedist.stats.conformal import Calibration

#: Flags under which no interval is given: the window is not like the calibration
#: sessions (or not a measurement at all), so no width has a guarantee.
WITHHOLD = frozenset(
    {
        "nonfinite",
        "clipped",
        "flat",
        "ood_spectrum",
        "ood_tones",
        "vehicle",
        "gap",
        "clock_step",
        "malformed",
        "nonfinite_prediction",
    }
)
#: Flags that widen the interval by this factor on the half-width (an assumption, not
#: calibrated: resampling and extrapolating past the trained labels add error of unknown
#: size, but the window is still a measurement of the kind calibrated).
WIDEN = {"resampled": 1.5, "ood_label": 1.5}


def interval(
    pred_ft: float | None, flags: Sequence[str], cal: Calibration | None, surface: str | None
) -> dict[str, list[float] | None] | None:
    """The intervals of one prediction, ``{"80": [lo, hi], ...}``, or None when withheld.

    Rule: any flag in :data:`WITHHOLD` withholds every level; each flag in :data:`WIDEN`
    multiplies the half-widths by its factor; a level with too few calibration sessions is
    ``None``. No calibration, or no prediction: None.

    Args:
        pred_ft: the prediction, ft (None: none was made).
        flags: the window's flags.
        cal: the calibration, or None.
        surface: the surface if known (None: the widest of the calibrated surfaces).
    """
    if cal is None or pred_ft is None or not np.isfinite(pred_ft) or WITHHOLD & set(flags):
        return None
    scale = float(np.prod([WIDEN[f] for f in set(flags) if f in WIDEN]))
    out: dict[str, list[float] | None] = {}
    for k, q in cal.half_widths(surface).items():
        if not np.isfinite(q):
            out[k] = None
        else:
            h = q * scale
            out[k] = [round(pred_ft - h, 3), round(pred_ft + h, 3)]
    return out


def annotate(
    x: np.ndarray,
    pred_ft: np.ndarray,
    calibration: dict | None,
    fs: float,
    *,
    resampled: bool = False,
    surface: str | None = None,
    model_flags: Sequence[Sequence[str]] | None = None,
) -> list[dict]:
    """``{"flags", "interval_ft"}`` for each window: what ``predict --json`` adds per window.

    Args:
        x: (n, 3, L) windows in g (as the model saw them).
        pred_ft: (n,) predictions (NaN where none was made).
        calibration: the predictor's calibration JSON, or None (flags of the signal only,
            no interval).
        fs: the model's sample rate, Hz.
        resampled: the windows were resampled to ``fs``.
        surface: the surface if known (None: the widest calibrated interval).
        model_flags: the model's own flags per window (``ordertrack``'s ``ood_tones``,
            ``fallback``), merged with the signal's.
    """
    cal = Calibration.from_dict(calibration) if calibration else None
    flags = guards.window_flags(x, pred_ft, calibration, fs, resampled=resampled)
    if model_flags is not None:
        flags = [sorted(set(f) | set(m)) for f, m in zip(flags, model_flags, strict=True)]
    out = []
    for p, f in zip(np.asarray(pred_ft, float).tolist(), flags, strict=True):
        out.append(
            {"flags": f, "interval_ft": interval(p if np.isfinite(p) else None, f, cal, surface)}
        )
    return out
