"""The Python API's helpers beside the estimator: data set to arrays, and simulation.

``brakedist.windows(ds, length)`` gives ``(X, y, groups)`` in aeon's layout for
:class:`~brakedist.estimator.BrakeDistanceRegressor`, ``brakedist.window_metadata(ds,
length)`` the same windows' metadata that a tracker fits on (as ``fit``'s keyword
arguments, or scikit-learn's routed ``params``); ``brakedist.simulate`` writes a data set
from physics (the ``brakedist simulate`` command).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from brakedist.data.dataset import Dataset, load_dataset
from brakedist.data.layout import PAPER_LENGTH, PAPER_SAMPLE_RATE
from brakedist.data.windows import build_windows, gather, labels_for
from brakedist.models.contract import window_meta
from brakedist.sim import ProtocolConfig, simulate_dataset

__all__ = ["simulate", "window_metadata", "windows"]


def windows(
    ds: Dataset | str | os.PathLike, length: int = PAPER_LENGTH, hop: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every window of every session's valid span, as arrays.

    Args:
        ds: a loaded data set, or the path of one (loaded, quietly).
        length: window length in samples (the paper's 6288 by default).
        hop: step between window starts; None means ``length // 2`` (the paper's 50 %).

    Returns:
        ``(X, y, groups)``: ``(n_cases, 3, length)`` float32 acceleration in g,
        ``(n_cases,)`` float32 labels in ft, and ``(n_cases,)`` int64 session ids (indices
        into ``ds.entries``) for grouped cross-validation.

    Raises:
        InputError: a data set that breaks the contract, or a bad length or hop.
    """
    if not isinstance(ds, Dataset):
        ds = load_dataset(ds, progress=False, min_window=length)
    table = build_windows(ds, range(ds.n_sessions), int(length), hop)
    return gather(ds, table), labels_for(ds, table), table.session.copy()


def window_metadata(
    ds: Dataset | str | os.PathLike, length: int = PAPER_LENGTH, hop: int | None = None
) -> dict[str, np.ndarray]:
    """The metadata of :func:`windows`' windows (the same windows, in the same order).

    Args:
        ds: a loaded data set, or the path of one (loaded, quietly).
        length: window length in samples.
        hop: step between window starts; None means ``length // 2``.

    Returns:
        ``{"groups", "surface", "speed_mph"}`` and ``measured_speed_mph`` where every
        session has one: ``est.fit(X, y, **meta)``, or ``params=meta`` in scikit-learn's
        cross-validation with metadata routing on.
    """
    if not isinstance(ds, Dataset):
        ds = load_dataset(ds, progress=False, min_window=length)
    meta = window_meta(ds, build_windows(ds, range(ds.n_sessions), int(length), hop))
    fields = ("groups", "surface", "speed_mph", "measured_speed_mph")
    return {k: getattr(meta, k) for k in fields if getattr(meta, k) is not None}


def simulate(
    out: str | os.PathLike,
    *,
    sessions_per_surface: int = 25,
    seed: int = 0,
    sample_rate: float = PAPER_SAMPLE_RATE,
    force: bool = False,
    progress: bool = False,
    **protocol,
) -> Path:
    """Write a simulated data set in the paper's layout (``brakedist simulate``).

    Args:
        out: data set folder to create.
        sessions_per_surface: sessions on each surface (the paper's 25).
        seed: seed of the data set; the same seed writes the same bytes.
        sample_rate: Hz.
        force: replace an existing data set.
        progress: show a progress bar.
        **protocol: any other :class:`~brakedist.sim.ProtocolConfig` field
            (``speeds_mph``, ``surfaces``, ``car_seed``, ...).

    Returns:
        The data set folder.

    Raises:
        InputError: a protocol that cannot be recorded, or an ``out`` that is not empty.
    """
    cfg = ProtocolConfig(
        sessions_per_surface=sessions_per_surface, seed=seed, sample_rate=sample_rate, **protocol
    )
    return simulate_dataset(out, cfg, force=force, progress=progress)
