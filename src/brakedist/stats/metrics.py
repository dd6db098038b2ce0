"""Errors in ft: per window and per session, by surface and speed class, over folds."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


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
    speed_class: Sequence[str],
) -> dict:
    """Errors per window and per session (a session's prediction: median of its windows).

    Args:
        pred: predictions per window, ft.
        label: labels per window, ft.
        session: session id per window.
        surface: surface per window.
        speed_class: nominal speed class per window (``data.layout.speed_class``).

    Returns:
        ``mae_ft``, ``rmse_ft``, ``p95_abs_err_ft``, ``by_surface``, ``by_speed_mph``,
        ``n_windows``, ``n_sessions`` (per window), and the same under ``per_session``.
    """
    pred = np.asarray(pred, float)
    label = np.asarray(label, float)
    session = np.asarray(session)
    surface = np.asarray(surface)
    speeds = np.asarray(speed_class)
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
