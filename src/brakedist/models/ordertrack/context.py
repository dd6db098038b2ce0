"""The order tracker with a context (``ordertrack+context``): the seconds before a window.

A quarter second holds 4 Hz bins, about the wheel rate itself, so the low wheel orders (the
radial force variation's harmonics and the wheels' imbalance, about orders 1-30, below
~200 Hz), which real cabins carry clearly where the tread comb is faint, are not resolved in
it. A car always has those seconds: the constant-speed span before the brake is 1.5-5 s long,
and a stream has its whole past. So a tracker with a context (``context_s`` > 0) reads each
window together with up to ``context_s`` of the signal before it, never a sample after the
window's end: its input is ``(N, 3, C + L)``, the ``C`` context samples first, NaN where
there were none (the span began later).

It is two trackers of one kind (:class:`~brakedist.models.ordertrack.tracker.OrderTracker`):

- the **window tracker**, the quarter-second tracker on the last ``L`` samples, for a window
  with less than ``context_read_s`` of context (at a span's start, a lone window);
- the **context tracker**, the same fit on the whole input (on the training windows with at
  least ``context_min_s`` of context), its match scored on
  ``context_band_hz`` (60-3000 Hz: the wheel orders from about 10 up, which the context
  resolves, and the tread comb where it is there): its templates learn whatever rolls with the
  wheel in that band, its fallback to the coarse speed is judged out of session as the window
  tracker's is.

``predict_details`` says which read each window (``speed_source``) and how much context it had
(``context_s``).

**The ood floor by the context a window holds.** A window's match score grows with the signal
it holds (finer bins resolve more of what rolls with the wheel), and the floor under which a
window is ``ood`` is the ``ood_quantile`` of out-of-session scores of training windows with at
least ``context_min_s`` of context. So a window at a span's start, with a quarter second of
context, fell under it far more often than one with a second: on tuning car 0 at 25 kHz 45 %
of the fresh windows with 0.25-0.5 s of context were ``ood`` against none with 1.2 s, though
their fine speeds read 0.18 mph RMS and the coarse speed they fell back to 0.58 (one-off
diagnostics; docs/ordertrack.md has the stored comparison). At fit, the training windows are
read by the finished templates and each window's score over its surface's floor is grouped by
the signal it holds, in steps of one window length (:func:`context_floor`); a group whose
median lies under that of the windows the floor was learned on lowers the floor of windows that
hold as little by that ratio (:func:`floor_scale`), never raises it. The floor of a window with
a full context is as it was.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from brakedist.models.ordertrack.config import OrderTrackConfig

#: The context ``ordertrack+context`` reads by default, s: the protocol's shortest valid span
#: (1.5 s; the feasibility check of the low orders read 1.5 s).
DEFAULT_CONTEXT_S = 1.5
#: The least context ``ordertrack+context`` reads a window with, s: a window's own length (the
#: signal read spans twice the window). Chosen on car 0 and checked on car 1 at 25 kHz and 1 kHz
#: (docs/ordertrack.md): the context tracker, fitted on 0.5 s of context or more, read the
#: windows with a quarter second of it better than the quarter-second tracker did.
CONTEXT_READ_S = 0.25
#: ``ordertrack+context`` judges its fallback on templates learned without each of this many
#: folds of sessions (``OrderTrackConfig.oos_folds``): on few training sessions the
#: leave-one-out judgement kept fine speeds that were worse than the coarse one.
CONTEXT_OOS_FOLDS = 5
#: ``ordertrack+context``'s window tracker keeps its band's span under 2.5 kHz
#: (``OrderTrackConfig.band_span_min``): at 1 kHz its windows without context are read on
#: 60-450 Hz. ``ordertrack`` itself keeps 150 Hz: on the robustness table's 12 sessions a
#: surface its leave-one-out fallback kept the noisier fine speeds (docs/ordertrack.md).
CONTEXT_BAND_SPAN_MIN = 7.5
#: Groups of :func:`context_floor`: a window and 1, 2, ... of these many window lengths of
#: context (the last holds every longer one).
FLOOR_CONTEXT_BINS = 5
#: The fewest training windows a group's median is taken over (fewer: its floor is kept).
FLOOR_MIN_WINDOWS = 10


def context_config(cfg: OrderTrackConfig) -> OrderTrackConfig:
    """The settings of the tracker that reads the context: the context band, no context of
    its own (it reads its whole input)."""
    return replace(cfg, band_hz=tuple(cfg.context_band_hz), context_s=0.0, precise_levels=True)


def context_floor(
    ratio: np.ndarray, held_s: np.ndarray, window_s: float, min_held_s: float
) -> np.ndarray:
    """The context tracker's floor by the signal a window holds (module docstring).

    Args:
        ratio: (N,) each training window's match score over its surface's floor, as the
            finished templates read it.
        held_s: (N,) the signal it holds, s (its window and its context).
        window_s: the window's length, s (the groups' step).
        min_held_s: the least signal the windows the floor was learned on hold, s.

    Returns:
        (2, ``FLOOR_CONTEXT_BINS``): row 0 each group's least signal held (s: a window and
        1, 2, ... window lengths of context), row 1 the factor on the floor there (<= 1; 1
        where the group has under ``FLOOR_MIN_WINDOWS`` windows).
    """
    ratio, held_s = np.asarray(ratio, float), np.asarray(held_s, float)
    edges = window_s * np.arange(2, FLOOR_CONTEXT_BINS + 2)
    ref = np.median(ratio[held_s >= min_held_s]) if (held_s >= min_held_s).any() else np.nan
    factor = np.ones(FLOOR_CONTEXT_BINS)
    group = _group(edges, held_s)
    for k in range(FLOOR_CONTEXT_BINS):
        m = group == k
        if m.sum() >= FLOOR_MIN_WINDOWS and np.isfinite(ref) and ref > 0:
            factor[k] = min(1.0, max(float(np.median(ratio[m])) / ref, 0.0))
    return np.stack([edges, factor])


def floor_scale(floor_context: np.ndarray | None, held_s: np.ndarray) -> np.ndarray | None:
    """(N,) the factor on each window's floor from the signal it holds (s), by the groups of
    :func:`context_floor` (under the first group's least: the first group's); None where the
    tracker has none (the quarter-second tracker, a file from before it)."""
    if floor_context is None:
        return None
    edges, factor = np.asarray(floor_context, float)
    group = np.clip(_group(edges, np.asarray(held_s, float)), 0, None)
    return factor[np.minimum(group, factor.size - 1)]


def _group(edges: np.ndarray, held_s: np.ndarray) -> np.ndarray:
    """Each window's group: the last edge it reaches, -1 under the first. A window that
    holds exactly an edge's signal (a count of samples over the rate, as the edge is one
    window's count times a whole number) reaches it, whatever the rounding of either."""
    return np.searchsorted(edges, held_s * (1 + 1e-9), side="right") - 1


def held_mask(X: np.ndarray) -> np.ndarray:
    """(N, M) True on the samples each row holds: the run that ends the row and is finite on
    every axis. A context the span lacked is NaN; a non-finite sample anywhere in the context
    (a value past float32's range, say) ends what is held there, as a break would.

    Args:
        X: (N, 3, M) windows with their context.
    """
    ok = np.isfinite(X).all(axis=1)  # (N, M)
    bad_after = np.flip(np.logical_or.accumulate(np.flip(~ok, -1), -1), -1)
    return ~bad_after


def held_samples(X: np.ndarray) -> np.ndarray:
    """Samples each row holds (:func:`held_mask`): its finite run up to its end.

    Args:
        X: (N, 3, M) windows with their context.
    """
    return held_mask(X).sum(-1)


def interleave(
    use: np.ndarray, on: dict[str, np.ndarray] | None, off: dict[str, np.ndarray] | None
) -> dict[str, np.ndarray]:
    """One table of per-window reads from two trackers' reads of complementary rows.

    Args:
        use: (N,) True on the rows ``on`` read (the context tracker's), False on ``off``'s.
        on: the reads of ``X[use]`` (None where no row is True).
        off: the reads of ``X[~use]`` (None where every row is True).

    Returns:
        Each key's (N,) array, rows in the order of ``use``.
    """
    parts = [(m, d) for m, d in ((use, on), (~use, off)) if d is not None]
    out = {}
    for k in parts[0][1]:
        col = np.empty(use.shape, dtype=np.result_type(*(d[k].dtype for _, d in parts)))
        for m, d in parts:
            col[m] = d[k]
        out[k] = col
    return out
