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


def context_config(cfg: OrderTrackConfig) -> OrderTrackConfig:
    """The settings of the tracker that reads the context: the context band, no context of
    its own (it reads its whole input)."""
    return replace(cfg, band_hz=tuple(cfg.context_band_hz), context_s=0.0, precise_levels=True)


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
