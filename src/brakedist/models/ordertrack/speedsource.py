"""Which speed a surface of the order tracker trusts: the fine (order-tracked) one or the
coarse (band-level) one, judged out of session on the training sessions.

Both candidates are scored by the distance error they give on the training sessions, each
session predicted from outside itself. Those errors are dominated by the labels' trial
scatter (+-1.5 ft), so on ~20 sessions a surface two good speeds tie within noise, and a
plain "lower mean error wins" hands a surface to the coarse speed by chance although the
fine one reads the tones far better (on the default set's fold 0, concrete: 1.36 against
1.42 ft out of session, while on fresh sessions the coarse speed erred by 0.73 mph and the
fine one by 0.05-0.2). So the coarse speed takes a surface only where it wins by more than
``z`` standard errors of the paired per-session difference: where the tones are gone
(a quiet tread), the fine search locks onto noise and loses by far more than that.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import lsq_linear

from brakedist.models.ordertrack.state import MAX_BRAKE_TERM, MAX_LAG_S_FT

#: The smallest braking term a fit may give, ft per (m/s)^2: ``1 / (2 mu g)`` in ft at a
#: friction of 100 g, far beyond any tyre's (0.2 at mu 0.8), so it binds only where the
#: labels themselves say no braking (a fit the model file would refuse: ``b > 0``).
MIN_BRAKE_TERM = 1e-3


def _bounded_lstsq(A: np.ndarray, y: np.ndarray, n_b: int) -> np.ndarray:
    """Least squares with the physics the model file checks: the lag column ``a`` (the
    first) in ``[0, MAX_LAG_S_FT]``, each braking column ``b`` in ``[MIN_BRAKE_TERM,
    MAX_BRAKE_TERM]``. Unconstrained least squares, where it already lies inside."""
    c = np.linalg.lstsq(A, y, rcond=None)[0]
    lo = np.array([0.0] + [MIN_BRAKE_TERM] * n_b)
    hi = np.array([MAX_LAG_S_FT] + [MAX_BRAKE_TERM] * n_b)
    if np.isfinite(c).all() and (c >= lo).all() and (c <= hi).all():
        return c
    # On few sessions a surface (3-5) the free fit can trade a negative lag for a steeper
    # braking term, or the reverse: the bounded fit keeps the nearest physical pair.
    return lsq_linear(A, y, bounds=(lo, hi), method="bvls").x


def distance_fit(v: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares ``d = a v + b v^2`` (no intercept), m/s -> ft, with ``a >= 0`` and
    ``b > 0`` (the bounds the model file checks; see :func:`_bounded_lstsq`).

    Args:
        v: session speeds, m/s.
        y: their distances, ft.

    Returns:
        ``[a, b]``.
    """
    v = np.asarray(v, float)
    return _bounded_lstsq(np.stack([v, v * v], 1), np.asarray(y, float), 1)


def distance_fit_shared(v: np.ndarray, y: np.ndarray, group: np.ndarray, n_groups: int):
    """Least squares ``d = a v + b_g v^2``: one ``a`` for all surfaces, ``b`` per surface.

    The ``v`` term is the distance covered before the full deceleration (the brake lag plus
    half the rise, ``a`` in s, times the speed): the brake system's delay, which does not
    depend on the road. Only ``b = 1 / (2 mu g)`` does. Fitting one ``a`` on every surface's
    sessions spends three parameters where a fit per surface spends four, on the same
    labels (their trial scatter, +-1.5 ft, is what the fit has to average out).

    Args:
        v: session speeds, m/s.
        y: their distances, ft.
        group: each session's surface index, 0 .. n_groups - 1 (each needs a session).
        n_groups: number of surfaces.

    Returns:
        (n_groups, 2): ``[a, b_g]`` per surface, the same ``a`` in every row; bounded as
        :func:`distance_fit`'s.
    """
    v, group = np.asarray(v, float), np.asarray(group)
    cols = [v] + [np.where(group == g, v * v, 0.0) for g in range(n_groups)]
    c = _bounded_lstsq(np.stack(cols, 1), np.asarray(y, float), n_groups)
    return np.stack([np.full(n_groups, c[0]), c[1:]], 1)


def choose_speed(
    candidates: dict[str, tuple[np.ndarray, np.ndarray]],
    y: np.ndarray,
    session: np.ndarray,
    y_session: np.ndarray,
    z: float,
) -> tuple[str, np.ndarray, dict[str, float]]:
    """Pick ``fine`` or ``coarse`` for one surface.

    Args:
        candidates: name -> (each window's out-of-session speed, m/s; each session's speed
            the distance fit is made on, m/s, one per entry of ``y_session``), for
            ``fine`` and ``coarse``.
        y: each window's distance, ft.
        session: each window's index into ``y_session``.
        y_session: each session's distance, ft.
        z: the coarse speed must win by more than this many standard errors of the paired
            per-session difference; 0 (or less): whichever has the lower MAE over windows,
            the rule before the margin.

    Returns:
        The name picked, its ``[a, b]`` and each candidate's out-of-session MAE (ft, over
        windows).
    """
    session = np.asarray(session)
    ids = np.unique(session)
    coef, mae, per_session = {}, {}, {}
    for name, (v_win, v_ses) in candidates.items():
        c = distance_fit(np.asarray(v_ses)[ids], np.asarray(y_session)[ids])
        err = np.abs(c[0] * v_win + c[1] * v_win**2 - y)
        coef[name], mae[name] = c, float(np.mean(err))
        per_session[name] = np.array([err[session == i].mean() for i in ids])
    if z <= 0:  # the plain rule (the tracker's before the margin): lower window MAE wins
        pick = "coarse" if mae["coarse"] < mae["fine"] else "fine"
    else:
        d = per_session["coarse"] - per_session["fine"]
        se = float(np.std(d, ddof=1) / np.sqrt(d.size)) if d.size > 1 else np.inf
        pick = "coarse" if d.mean() < -z * se else "fine"
    return pick, coef[pick], mae
