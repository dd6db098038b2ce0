"""The order tracker's prediction-time search: each window's shift against its surface's
template, near the coarse speed, and a second, wider look where that match is weak."""

from __future__ import annotations

import numpy as np

from brakedist.models.ordertrack.logspec import best_shift, peak_of, shift_scores
from brakedist.models.ordertrack.state import TrackerState
from brakedist.units import MPH


def _scores(S, st, pick):
    """Every shift's score of each window against its surface's template (computed once:
    both searches below take their peaks from it)."""
    n_k = int(st.shift_range[1] - st.shift_range[0] + 1)
    scores = np.empty((len(S), n_k), np.float32)
    for j in np.unique(pick):
        m = pick == j
        scores[m] = shift_scores(
            S[m] - st.fixed[j], st.templates[j], *st.shift_range, tuple(st.band_bins)
        )
    return scores


def _search(scores, st, center, half):
    """Best shift (bins) and its score within ``half`` bins of ``center``, and the edge flag."""
    k, score = peak_of(scores, int(st.shift_range[0]), center, half)
    return k, score, np.abs(k - center) > 0.98 * half


def match_speed(S, st: TrackerState, cfg, pick: np.ndarray, lc: np.ndarray, floor_scale=None):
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
    3. A weak peak is taken all the same where every surface's template, searched as in 2,
       puts its peak at the same speed (within ``agree_tol``) and each matches at least
       ``agree_min`` times its floor (:func:`_agree`).
    4. Windows left weak are ``ood``: their tones are not the learned ones (another tyre, or
       too quiet to track), and the tracker falls back to the coarse speed there.

    Args:
        S: (N, 3, U) whitened log-frequency spectra.
        st: the fitted tracker's state.
        cfg: its :class:`OrderTrackConfig`.
        pick: (N,) surface index of each window.
        lc: (N,) coarse log speed, m/s.
        floor_scale: (N,) a factor on each window's floors (every surface's), from the
            signal it holds (:func:`.context.floor_scale`); None: 1.

    Returns:
        ``(v, score, ood)``: the fine speed (m/s), the match score, the ``ood`` flag.
    """
    # The coarse speed is on the common scale; the template of surface j sits
    # ``surface_offset[j]`` from it.
    center = (lc - np.log(cfg.v_ref_mps) - st.surface_offset[pick]) / cfg.du
    sigma_bins = st.speed_sigma[0] / cfg.du
    scores = _scores(S, st, pick)
    k, score, edge = _search(scores, st, center, cfg.nsig * sigma_bins)
    scale = np.ones(len(S)) if floor_scale is None else np.asarray(floor_scale, float)
    floor = st.score_floor[pick] * scale
    weak = (score < floor) | edge
    if cfg.research_nsig > cfg.nsig and weak.any():
        w = np.flatnonzero(weak)
        k2, s2, edge2 = _search(scores[w], st, center[w], cfg.research_nsig * sigma_bins)
        take = (s2 >= cfg.research_accept * floor[w]) & ~edge2
        if cfg.agree_tol > 0 and len(st.templates) > 1:
            take |= _agree(S[w], st, cfg, pick[w], lc[w], k2, s2 / floor[w], edge2, scale[w])
        k[w[take]], score[w[take]] = k2[take], s2[take]
        weak[w[take]] = False
    v = cfg.v_ref_mps * np.exp(k * cfg.du + st.surface_offset[pick])
    return v, score, weak


def _agree(S, st, cfg, pick, lc, k_pick, ratio_pick, edge_pick, scale):
    """Where the surfaces' templates agree on a weak window's speed (step 3 of
    :func:`match_speed`).

    The templates of the surfaces are built from different sessions, but the tyre that
    rolls on them is the same, so its tones sit at one speed in all of them; a chance peak
    (an engine order, a fixed mode, noise) has no reason to. Below the trained speeds the
    match is weaker than the floor and the coarse speed and the surface err most, yet the
    templates still agree on the right speed (docs/ordertrack.md has the measurements). A
    tyre with another pitch count also matches both templates at one (wrong) speed, but
    more weakly: the ``agree_min`` bar on the weaker of the matches keeps most of those out.

    Args:
        S: (M, 3, U) spectra of the weak windows.
        st: the fitted tracker's state.
        cfg: its :class:`OrderTrackConfig`.
        pick: (M,) surface index of each window.
        lc: (M,) its coarse log speed, m/s.
        k_pick: (M,) the picked surface's peak (the second search's), bins.
        ratio_pick: (M,) that peak's score over the picked surface's floor.
        edge_pick: (M,) that peak sits at the search's edge.
        scale: (M,) the factor on each window's floors (:func:`match_speed`'s).

    Returns:
        (M,) True where the peak is taken.
    """
    du, half = cfg.du, cfg.research_nsig * st.speed_sigma[0] / cfg.du
    u = k_pick * du + st.surface_offset[pick]  # log speed / v_ref on the common scale
    lo, hi, ok = u.copy(), u.copy(), ~edge_pick & (ratio_pick >= cfg.agree_min)
    for j in range(len(st.templates)):
        other = pick != j
        if not (other & ok).any():
            continue
        sj = np.full(len(S), -np.inf)
        kj, edge = np.zeros(len(S)), np.ones(len(S), bool)
        m = np.flatnonzero(other & ok)
        center = (lc[m] - np.log(cfg.v_ref_mps) - st.surface_offset[j]) / du
        kj[m], sj[m], edge[m] = _search(_scores(S[m], st, np.full(m.size, j)), st, center, half)
        uj = kj * du + st.surface_offset[j]
        ok &= ~other | (~edge & (sj >= cfg.agree_min * st.score_floor[j] * scale))
        lo, hi = np.where(other, np.minimum(lo, uj), lo), np.where(other, np.maximum(hi, uj), hi)
    return ok & (hi - lo < cfg.agree_tol)


def read_back(S, fixed, templates, offset, s_win, v_win, kr, band, cfg):
    """Each training window's speed as the finished templates read it, m/s.

    The template/speed alternation pins each surface's speeds on the nominal column, then
    rebuilds the template at them; on some cars the rebuilt template reads its own windows
    a few per cent off the speeds it was built at, and the alternation does not settle
    (docs/ordertrack.md, ``read_fit``). The distance fit must be made on the speeds that
    prediction gives, or that gap becomes a distance bias (``d`` grows as ``v^2``: 2 % of
    speed is 4 % of the braking part). So the windows are read once more against the final
    templates, searched as the alternation does (+- ``train_search_mph`` around the
    session's speed), each with its surface's offset.

    Args:
        S: (N, 3, U) whitened log-frequency spectra of the training windows.
        fixed: each surface's fixed part, (3, U).
        templates: each surface's speed-scaled template, (3, U').
        offset: (n_surfaces,) log offset of each surface's template from the common scale.
        s_win: (N,) surface index of each window.
        v_win: (N,) its session's current speed, m/s (the centre of the search).
        kr: (lowest, highest) shift searched, bins.
        band: the correlation band, bins.
        cfg: the :class:`OrderTrackConfig`.
    """
    v = np.empty(len(S))
    for j in np.unique(s_win):
        m = s_win == j
        center = (np.log(v_win[m] / cfg.v_ref_mps) - offset[j]) / cfg.du
        half = np.log1p(cfg.train_search_mph * MPH / v_win[m]) / cfg.du
        k, _ = best_shift(S[m] - fixed[j], templates[j], *kr, band, center, half)
        v[m] = cfg.v_ref_mps * np.exp(k * cfg.du + offset[j])
    return v
