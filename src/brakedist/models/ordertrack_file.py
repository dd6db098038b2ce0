"""The order tracker's file: ``numpy.savez`` arrays and its settings as JSON, never a pickle."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from brakedist.errors import InputError
from brakedist.io import atomic_write
from brakedist.models.ordertrack_config import OrderTrackConfig

FORMAT = "brakedist-ordertrack-2"


def save_tracker(tracker, path: str | Path) -> None:
    """Write a fitted tracker's state as ``.npz`` with its settings as JSON inside.

    Args:
        tracker: a fitted ``OrderTracker``.
        path: destination file (written atomically).
    """
    meta = {
        "sample_rate": tracker.sample_rate,
        "config": asdict(tracker.config),
        "surfaces": tracker.surfaces,
        "format": FORMAT,
    }
    fusion = getattr(tracker, "speed_fusion", None)
    if fusion is not None:  # ordertrack+speed: the blend with a measured speed, as JSON
        meta["speed_fusion"] = fusion.to_dict()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    atomic_write(path, lambda fh: np.savez(fh, meta=blob, **tracker.state))


def read_tracker(path: str | Path) -> tuple[dict, OrderTrackConfig, dict[str, np.ndarray]]:
    """Read what :func:`save_tracker` wrote (never unpickles).

    Returns:
        The metadata, the settings and the state arrays.

    Raises:
        InputError: not a readable ordertrack file.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            state = {k: z[k] for k in z.files if k != "meta"}
        # A file from before the second search (or the templates' agreement) predicts as it
        # did when it was written; one from before the shared lag or the read-back fit says
        # how it was fitted.
        cfg = {
            "research_nsig": 0.0,
            "shared_lag": False,
            "read_fit": False,
            "agree_tol": 0.0,
            "coarse_k": 0,
            **meta["config"],
        }
        cfg = OrderTrackConfig(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()}
        )
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"not an ordertrack model ({type(err).__name__})", file=path) from None
    if meta.get("format") != FORMAT:
        raise InputError("not an ordertrack model (unknown format)", file=path)
    _check_state(state, cfg, path)
    return meta, cfg, state


# What prediction reads from the state; the coarse speed's arrays depend on its estimator.
_STATE_KEYS = (
    "grid", "band_bins", "shift_range", "templates", "fixed", "feat_mean", "feat_scale",
    "surf_coef", "surf_intercept", "speed_sigma", "dist_coef", "surface_offset",
    "use_coarse", "score_floor",
)  # fmt: skip


def _check_state(state: dict, cfg: OrderTrackConfig, path) -> None:
    """One line, not a KeyError at the first prediction, for a file missing what it needs."""
    need = _STATE_KEYS + (
        ("coarse_feats", "coarse_logv") if cfg.coarse_k > 0 else ("speed_coef", "speed_intercept")
    )
    missing = [k for k in need if k not in state]
    if missing:
        raise InputError(f"ordertrack model lacks {', '.join(missing)}", file=path)
    if cfg.coarse_k > 0:
        Z, lv, mean = state["coarse_feats"], state["coarse_logv"], state["feat_mean"]
        if Z.ndim != 2 or Z.shape != (lv.size, mean.size) or lv.size == 0:
            raise InputError(
                f"ordertrack model: coarse_feats {Z.shape} does not match "
                f"{lv.size} coarse_logv and {mean.size} features",
                file=path,
            )
