"""Metrics and tables: errors in ft, per window and per session, by surface and speed."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from brakedist.data.contract import speed_class
from brakedist.deploy.conformal import LEVELS, coverage, interval_columns, level_key
from brakedist.io import write_text_atomic


def _errors(pred: np.ndarray, label: np.ndarray) -> dict[str, float]:
    err = np.abs(np.asarray(pred, float) - np.asarray(label, float))
    if err.size == 0:
        return {"mae_ft": float("nan"), "rmse_ft": float("nan"), "p95_abs_err_ft": float("nan")}
    return {
        "mae_ft": float(err.mean()),
        "rmse_ft": float(np.sqrt((err**2).mean())),
        "p95_abs_err_ft": float(np.percentile(err, 95)),
    }


def _grouped(pred, label, keys) -> dict[str, float]:
    keys = np.asarray(keys)
    return {
        str(k): float(np.mean(np.abs(pred[keys == k] - label[keys == k])))
        for k in sorted(set(keys.tolist()))
    }


def metrics(
    pred: np.ndarray,
    label: np.ndarray,
    session: np.ndarray,
    surface: Sequence[str],
    speed_mph: Sequence[float],
) -> dict:
    """Errors per window and per session (a session's prediction: median of its windows).

    Args:
        pred: predictions per window, ft.
        label: labels per window, ft.
        session: session id per window.
        surface: surface per window.
        speed_mph: nominal speed per window, mph.

    Returns:
        ``mae_ft``, ``rmse_ft``, ``p95_abs_err_ft``, ``by_surface``, ``by_speed_mph``,
        ``n_windows``, ``n_sessions`` (per window), and the same under ``per_session``.
    """
    pred = np.asarray(pred, float)
    label = np.asarray(label, float)
    session = np.asarray(session)
    surface = np.asarray(surface)
    speeds = np.asarray([speed_class(s) for s in speed_mph])
    out = _errors(pred, label)
    out["by_surface"] = _grouped(pred, label, surface)
    out["by_speed_mph"] = _grouped(pred, label, speeds)
    out["n_windows"] = int(pred.size)
    ids = np.unique(session)
    out["n_sessions"] = int(ids.size)
    first = np.array([np.flatnonzero(session == s)[0] for s in ids], dtype=int)
    s_pred = np.array([np.median(pred[session == s]) for s in ids])
    s_label = label[first]
    per = _errors(s_pred, s_label)
    per["by_surface"] = _grouped(s_pred, s_label, surface[first])
    per["by_speed_mph"] = _grouped(s_pred, s_label, speeds[first])
    per["n_sessions"] = int(ids.size)
    out["per_session"] = per
    return out


def summarize_folds(values: Sequence[float]) -> dict[str, float]:
    """Mean and (sample) standard deviation over folds; std is 0 for a single fold.

    Args:
        values: one figure per fold.
    """
    v = np.asarray([x for x in values if np.isfinite(x)], float)
    if v.size == 0:
        return {"mean": float("nan"), "std": float("nan"), "n": 0}
    return {
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
        "n": int(v.size),
    }


def add_intervals(folder, cal, *, same_as_calibration: bool = False) -> dict:
    """Add the calibrated intervals to ``folder/predictions.csv`` and score their coverage.

    Columns ``lo80_ft, hi80_ft, lo90_ft, hi90_ft, lo95_ft, hi95_ft`` (empty where a level
    is withheld for too few calibration sessions) are appended, Mondrian by each window's
    known surface. The window guards of ``predict``/``stream`` are not applied here: the
    sessions of a data set passed its contract checks.

    predictions.csv is read back because ``experiments.runs`` writes it; the intervals
    belong in that writer once it takes extra columns.

    Args:
        folder: the folder ``evaluate`` wrote (its predictions.csv).
        cal: the run's :class:`~brakedist.deploy.conformal.Calibration`.
        same_as_calibration: the scored sessions are the calibration sessions (then the
            coverage is no test, and says so).

    Returns:
        ``{"by_surface": coverage, "surface_unknown": coverage with the widest interval,
        "note"}`` (see :func:`brakedist.deploy.conformal.coverage`).
    """
    path = Path(folder) / "predictions.csv"
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    head, body = rows[0], rows[1:]
    col = {name: i for i, name in enumerate(head)}
    pred = np.array([float(r[col["prediction_ft"]]) for r in body])
    label = np.array([float(r[col["label_ft"]]) for r in body])
    surface = [r[col["surface"]] for r in body]
    session = np.array([r[col["file"]] for r in body])
    ivl = interval_columns(pred, surface, cal)
    names = [f"{side}{level_key(lv)}_ft" for lv in LEVELS for side in ("lo", "hi")]
    keep = [i for i, name in enumerate(head) if name not in names]  # a second evaluate
    lines = [",".join([head[i] for i in keep] + names)]
    for j, r in enumerate(body):
        vals = [f"{ivl[n][j]:.4f}" if np.isfinite(ivl[n][j]) else "" for n in names]
        lines.append(",".join([r[i] for i in keep] + vals))
    write_text_atomic(path, "\n".join(lines) + "\n")
    return {
        "by_surface": coverage(pred, label, session, surface, cal),
        "surface_unknown": coverage(pred, label, session, surface, cal, surface_known=False),
        "note": "on the calibration sessions: not a test of coverage"
        if same_as_calibration
        else "sessions no calibration saw",
    }
