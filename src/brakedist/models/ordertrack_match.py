"""The order tracker's prediction-time search: each window's shift against its surface's
template, near the coarse speed, and a second, wider look where that match is weak."""

from __future__ import annotations

import numpy as np

from brakedist.models.logspec import peak_of, shift_scores


def _scores(S, st, pick):
    """Every shift's score of each window against its surface's template (computed once:
    both searches below take their peaks from it)."""
    n_k = int(st["shift_range"][1] - st["shift_range"][0] + 1)
    scores = np.empty((len(S), n_k), np.float32)
    for j in np.unique(pick):
        m = pick == j
        scores[m] = shift_scores(
            S[m] - st["fixed"][j], st["templates"][j], *st["shift_range"], tuple(st["band_bins"])
        )
    return scores


def _search(scores, st, center, half):
    """Best shift (bins) and its score within ``half`` bins of ``center``, and the edge flag."""
    k, score = peak_of(scores, int(st["shift_range"][0]), center, half)
    return k, score, np.abs(k - center) > 0.98 * half


def match_speed(S, st: dict, cfg, pick: np.ndarray, lc: np.ndarray):
    """The fine speed of each window and whether it is trusted.

    1. The best shift within ``+- nsig`` coarse-speed sigmas of the coarse speed ``lc``.
    2. Where that match is weaker than the surface's ``score_floor`` or sits at the search's
       edge, the coarse speed may be the one that is wrong: at the ends of the trained speed
       range it errs by more than ``nsig`` sigmas (a regression on band levels is pulled
       towards the speeds it was trained on), and the true shift, outside the search,
       matches as well as the training windows do. So the shift is searched again within
       ``+- research_nsig`` sigmas and taken where it matches at least ``research_accept``
       times the floor (a wider search offers chance peaks more room, so the bar is higher)
       and is not at that search's edge (0: no second search).
    3. Windows left weak are ``ood``: their tones are not the learned ones (another tyre, or
       too quiet to track), and the tracker falls back to the coarse speed there.

    Args:
        S: (N, 3, U) whitened log-frequency spectra.
        st: the fitted tracker's state.
        cfg: its :class:`OrderTrackConfig`.
        pick: (N,) surface index of each window.
        lc: (N,) coarse log speed, m/s.

    Returns:
        ``(v, score, ood)``: the fine speed (m/s), the match score, the ``ood`` flag.
    """
    # The coarse speed is on the common scale; the template of surface j sits
    # ``surface_offset[j]`` from it.
    center = (lc - np.log(cfg.v_ref_mps) - st["surface_offset"][pick]) / cfg.du
    sigma_bins = st["speed_sigma"][0] / cfg.du
    scores = _scores(S, st, pick)
    k, score, edge = _search(scores, st, center, cfg.nsig * sigma_bins)
    floor = st["score_floor"][pick]
    weak = (score < floor) | edge
    if cfg.research_nsig > cfg.nsig and weak.any():
        w = np.flatnonzero(weak)
        k2, s2, edge2 = _search(scores[w], st, center[w], cfg.research_nsig * sigma_bins)
        take = (s2 >= cfg.research_accept * floor[w]) & ~edge2
        k[w[take]], score[w[take]] = k2[take], s2[take]
        weak[w[take]] = False
    v = cfg.v_ref_mps * np.exp(k * cfg.du + st["surface_offset"][pick])
    return v, score, weak
