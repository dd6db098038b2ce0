"""The order tracker's common speed scale, pinned by the nominal speed column.

The rolling tones fix every training session's speed up to one common factor
(:mod:`~brakedist.models.ordertrack`); the only absolute reference data_entry.csv holds is
the nominal ``speed_mph`` the driver aimed at, the exact speed lying within a tolerance band
around it (the paper's protocol: +-2 mph). Session ``i`` gives

    v_nominal_i = s * est_i + r_i,

``est_i`` the tracker's speed up to the factor ``s`` and ``r_i`` the driver's error (in
speed units: a tolerance is stated in mph, not in per cent). The mean of ``r`` over ``N``
sessions pins ``s`` to ``sd(r) / sqrt(N)``. But the protocol bounds ``r``: where the drivers'
errors spread evenly over the band, the sessions at its two edges pin ``s`` to about
``width / N`` (the midrange, the efficient location estimate for a flat error), 3-4x tighter
than the mean at N = 50; where the errors crowd the band's centre the mean is the better
estimate. No contract says which, so the shape is fitted: ``r`` is taken as a generalised
normal (shape ``beta``: 1 Laplace, 2 normal, towards a flat band as ``beta`` grows), ``s``
is its maximum-likelihood location and ``beta`` the grid value (``BETAS``) of the highest
profile likelihood. Its standard error comes from a parametric bootstrap of the fitted
error (the shape chosen again in every draw, so the choice's own noise is in it). It takes
the session speeds as exact up to the factor: the tracker's own session-speed noise blurs
the band's edges, which 50 residuals cannot show (a band blurred by a normal, fitted to
them, takes the blur to 0), so the stated error is low where that noise is large
(docs/ordertrack.md, ``pin_scale``).

A session whose tracked speed is wrong (a wrong peak) would widen the fitted error and pull
``beta`` towards the median, which pins a flat band worse than the mean does; so sessions
whose residual (at the trimmed mean's factor) lies more than ``STRAY`` half-widths from the
median residual are left out first, the half-width taken from the central 80 % (``(q90 -
q10) / 1.6``, exact for a flat band; 1.6 sigma for a normal one). With fewer than
``MIN_SESSIONS`` sessions the shape cannot be told and the tracker's earlier estimate is
kept: a 20 %-trimmed mean of the log ratios.
"""

from __future__ import annotations

import numpy as np
from scipy.special import gammaln, logsumexp
from scipy.stats import gennorm, trim_mean

#: Shapes tried (1: Laplace, 2: normal, 64: as flat as a uniform band to the likelihood).
BETAS = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0, 48.0, 64.0)
#: Below this many sessions the shape is not fitted (trimmed mean of the log ratios).
MIN_SESSIONS = 10
#: The factor is searched within exp(+-SEARCH) of the trimmed mean's (10 %: that mean's own
#: error is ~1 % with 50 sessions, ~3 % with 10).
SEARCH = 0.1
#: Residuals beyond this many half-widths of the band from the median are left out (a flat
#: band's sessions lie within 1; a normal error's within 2 for all but 0.14 %).
STRAY = 2.0
#: Draws x sessions the bootstrap spends at most (below 20 draws: 20).
BOOT_SESSIONS = 20_000
#: Grid points x sessions x draws held at once in the bootstrap (~16 MB a float64 array).
CHUNK = 2_000_000
#: Points of each of the two grids the factor is searched on (coarse, then fine).
GRID = 81
#: Parametric bootstrap draws for the standard error (fixed seed: a fit is deterministic).
N_BOOT = 100


def _loglik(r: np.ndarray, beta: float) -> np.ndarray:
    """Profile log-likelihood of residuals ``r`` (..., N) under a generalised normal of
    shape ``beta``, its width at its maximum-likelihood value."""
    n = r.shape[-1]
    with np.errstate(divide="ignore"):
        log_abs = np.log(np.abs(r))
    # width: alpha^beta = beta * mean |r|^beta, in logs (|r|^64 stays finite)
    log_alpha = (np.log(beta) + logsumexp(beta * log_abs, axis=-1) - np.log(n)) / beta
    return n * (np.log(beta) - np.log(2.0) - log_alpha - gammaln(1.0 / beta)) - n / beta


def _best(vn: np.ndarray, est: np.ndarray, g0: np.ndarray, beta: float):
    """The log factor maximising the likelihood for one shape, per row of ``vn`` (R, N):
    a coarse grid then a fine one (-sum |r|^beta is concave in the factor, so one peak)."""
    rows = np.arange(vn.shape[0])[:, None]
    g, ll = g0[:, None], None
    # coarse: steps of 2.5e-3; fine: +-1.25 coarse steps in steps of 7.8e-5 (0.008 %)
    for half, n in ((SEARCH, GRID), (1.25 * 2 * SEARCH / (GRID - 1), GRID)):
        grid = g + np.linspace(-half, half, n)[None, :]  # (R, G)
        r = vn[:, None, :] - np.exp(grid)[:, :, None] * est[None, None, :]
        ll = _loglik(r, beta)
        i = np.argmax(ll, axis=1)[:, None]
        g, ll = grid[rows, i], ll[rows, i]
    return g[:, 0], ll[:, 0]


def _fit(vn: np.ndarray, est: np.ndarray, g0: np.ndarray):
    """Per row: (log factor, shape, width) of the best shape on ``BETAS``."""
    best = [_best(vn, est, g0, b) for b in BETAS]
    k = np.argmax(np.stack([ll for _, ll in best]), axis=0)
    g = np.stack([gi for gi, _ in best])[k, np.arange(vn.shape[0])]
    beta = np.asarray(BETAS)[k]
    r = vn - np.exp(g)[:, None] * est[None, :]
    alpha = (beta * np.mean(np.abs(r) ** beta[:, None], axis=1)) ** (1.0 / beta)
    return g, beta, alpha


def pin_scale(v_nominal: np.ndarray, est: np.ndarray, n_boot: int = N_BOOT) -> dict:
    """The common factor that puts the tracker's session speeds on the nominal column's scale.

    Args:
        v_nominal: (N,) each session's nominal speed, m/s (data_entry.csv's column).
        est: (N,) the tracker's speed of the same sessions, up to one common factor, m/s.
        n_boot: bootstrap draws for the standard error (0: none, ``se`` is NaN); fewer
            with many sessions (``BOOT_SESSIONS // n``, at least 20), where each costs more
            and the error is small anyway.

    Returns:
        ``log_factor``: multiply ``est`` by ``exp(log_factor)``; ``se``: its standard error
        (natural log units); ``beta``: the fitted error shape (None: trimmed mean, too few
        sessions); ``width_mps``: the fitted error's width ``alpha`` (None likewise);
        ``left_out``: sessions left out as stray (0 with too few sessions);
        ``trimmed_log_factor``: the 20 %-trimmed mean's factor (the estimate before, kept
        for comparison).
    """
    vn, est = np.asarray(v_nominal, float), np.asarray(est, float)
    dev = np.log(vn) - np.log(est)
    g0 = float(trim_mean(dev, 0.2))
    if vn.size < MIN_SESSIONS:
        se = float(np.std(dev, ddof=1) / np.sqrt(dev.size)) if dev.size > 1 else np.nan
        return {
            "log_factor": g0,
            "se": se,
            "beta": None,
            "width_mps": None,
            "left_out": 0,
            "trimmed_log_factor": g0,
        }
    r0 = vn - np.exp(g0) * est
    q10, q50, q90 = np.quantile(r0, [0.1, 0.5, 0.9])
    keep = np.abs(r0 - q50) <= STRAY * (q90 - q10) / 1.6
    vn, est = vn[keep], est[keep]
    g, beta, alpha = _fit(vn[None, :], est, np.array([g0]))
    se = np.nan
    n_boot = min(n_boot, max(20, BOOT_SESSIONS // vn.size)) if n_boot > 0 else 0
    if n_boot > 0:
        rng = np.random.default_rng(0)
        r = gennorm.rvs(beta[0], scale=alpha[0], size=(n_boot, vn.size), random_state=rng)
        vb = np.exp(g[0]) * est[None, :] + r
        step = max(1, CHUNK // (GRID * vn.size))  # draws a pass: (draws, grid, sessions) bounded
        chunks = [vb[i : i + step] for i in range(0, n_boot, step)]
        g_b = np.concatenate([_fit(c, est, np.full(len(c), g[0]))[0] for c in chunks])
        se = float(np.std(g_b, ddof=1)) if n_boot > 1 else np.nan
    return {
        "log_factor": float(g[0]),
        "se": se,
        "beta": float(beta[0]),
        "width_mps": float(alpha[0]),
        "left_out": int((~keep).sum()),
        "trimmed_log_factor": g0,
    }
