"""The order tracker's fit: templates, surface classifier, coarse speed and distance fit.

:meth:`OrderTracker.fit <brakedist.models.ordertrack.tracker.OrderTracker.fit>` calls
:func:`fit_state` with the windows and their metadata (the model contract's); the steps are
those of the tracker's module docstring (1-7). truth.csv is never read.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.stats import trim_mean

from brakedist.data.layout import BAND_TOP_FRACTION
from brakedist.errors import InputError
from brakedist.models.ordertrack.coarse import fit_coarse
from brakedist.models.ordertrack.config import OrderTrackConfig
from brakedist.models.ordertrack.logspec import best_shift, shift, spectra, template
from brakedist.models.ordertrack.match import read_back
from brakedist.models.ordertrack.scale import pin_scale
from brakedist.models.ordertrack.speedsource import choose_speed, distance_fit_shared
from brakedist.models.ordertrack.state import LogGrid, TrackerState
from brakedist.models.ordertrack.vehicle_check import ROLLING_FRACTION, rolling_level
from brakedist.units import MPH


@dataclass(frozen=True)
class TrackerFit:
    """What :func:`fit_state` learns: the state, and what the fit found on the way.

    Only ``surfaces`` and ``state`` are the tracker's (a model file holds them, so a loaded
    tracker has them as a fitted one does); the other three are the fit's own outputs, about
    its training windows, which a file does not hold: the tracker keeps this whole result as
    ``OrderTracker.fit_report`` until it is saved and loaded (None after a load).

    Attributes:
        surfaces: the training surfaces, sorted (the state's surface axis).
        state: what prediction reads (saved in model.npz).
        scale_fit: :func:`~brakedist.models.ordertrack.scale.pin_scale`'s result (its
            standard error is in the state, ``scale_se``).
        out_of_session_mae_ft: per surface, the fine and coarse speeds' distance errors out
            of session (what chose between them).
        out_of_session_speed_mps: (N,) the speed read off each training window from outside
            its session (an honest input for the fusion with a measured speed, fitted with
            the tracker).
    """

    surfaces: list[str]
    state: TrackerState
    scale_fit: dict
    out_of_session_mae_ft: dict
    out_of_session_speed_mps: np.ndarray


def _grid(cfg: OrderTrackConfig, sample_rate: float, v_lo: float, v_hi: float):
    """The log grid's frequency span, Hz: the band at every trained speed, below Nyquist."""
    r = v_hi / v_lo
    hi = min(cfg.band_hz[1] * r * 1.03, BAND_TOP_FRACTION * sample_rate)
    return cfg.band_hz[0] / r * 0.97, hi


def window_band(cfg: OrderTrackConfig, sample_rate: float) -> tuple[float, float]:
    """``band_hz`` as a tracker fitted at ``sample_rate`` scores it (``band_span_min``):
    where 0.45 fs leaves the band narrower than that ratio, its bottom comes down to keep
    it, no lower than ``context_band_hz``'s bottom; elsewhere ``band_hz`` as it is.

    Args:
        cfg: the tracker's settings.
        sample_rate: Hz of the windows.
    """
    lo, hi = (float(f) for f in cfg.band_hz)
    top = min(hi, BAND_TOP_FRACTION * sample_rate)
    if cfg.band_span_min > 0 and top < cfg.band_span_min * lo:
        lo = max(top / cfg.band_span_min, min(lo, float(cfg.context_band_hz[0])))
    return lo, hi


def _bins(cfg: OrderTrackConfig, v: np.ndarray) -> np.ndarray:
    """Shift, in grid bins, of speed ``v`` from the reference speed."""
    return np.log(np.asarray(v) / cfg.v_ref_mps) / cfg.du


#: The narrowest band the match may be scored on, as a ratio of its edges (L: half an octave
#: and more holds some tens of the comb's harmonics at the trained speeds).
MIN_BAND_RATIO = 1.5


def band_bins(u: np.ndarray, cfg: OrderTrackConfig, kr: tuple[int, int], sample_rate: float):
    """Grid indices ``(b0, b1)`` of the band the match is scored on.

    ``band_hz`` on the grid, with its top lowered where needed so that every searched shift
    ``k`` in ``kr`` reads the template on the grid (the score reads ``T(u - k)`` over the band,
    so ``b1 - kr[0]`` must not pass the grid's end). The grid's margin covers that wherever
    0.45 fs is above it (25 kHz: the band is ``band_hz`` exactly); where 0.45 fs cuts the grid
    (below about 18 kHz) the top comes down to what the slowest searched speed allows.

    Args:
        u: the log-frequency grid.
        cfg: the tracker's settings.
        kr: (lowest, highest) searched shift, bins.
        sample_rate: Hz of the windows (named in the error).

    Raises:
        InputError: a band narrower than ``MIN_BAND_RATIO`` is left (the rate is too low).
    """
    b0 = int(np.searchsorted(u, np.log(cfg.band_hz[0])))
    b1 = min(int(np.searchsorted(u, np.log(cfg.band_hz[1]))), u.size + kr[0])
    if b1 - b0 < np.log(MIN_BAND_RATIO) / cfg.du:
        top = float(np.exp(u[0] + (b1 - 1) * cfg.du)) if b1 > 0 else 0.0
        need = sample_rate * MIN_BAND_RATIO * cfg.band_hz[0] / max(top, 1e-9)
        raise InputError(
            f"ordertrack at {sample_rate:g} Hz: band {cfg.band_hz[0]:g}-{top:.0f} Hz, under "
            f"{MIN_BAND_RATIO:g}x; needs at least {need:.0f} Hz or a lower band_hz"
        )
    return b0, b1


def _check_training(X: np.ndarray, y: np.ndarray, groups: np.ndarray, surfaces: np.ndarray):
    """The surfaces to learn, sorted; refused: windows of another shape, one surface only,
    or fewer than two sessions of a surface."""
    if X.ndim != 3 or X.shape[1] != 3 or len(X) != len(y):
        raise InputError(f"ordertrack: X must be (n, 3, L) with one label each, got {X.shape}")
    names = sorted(set(surfaces.tolist()))
    if len(names) < 2:
        raise InputError(
            f"ordertrack needs training sessions on at least two surfaces (its surface "
            f"classifier), got only {names[0] if names else 'none'}"
        )
    for s in names:
        if np.unique(groups[surfaces == s]).size < 2:
            raise InputError(f"ordertrack needs at least two training sessions on {s}")
    return names


@dataclass(frozen=True)
class _Training:
    """The training windows as the fit reads them (step 1): spectra on the log grid,
    band features, and which session and surface each window is of."""

    S: np.ndarray  # (N, 3, n_u) log spectra on the grid
    feats: np.ndarray  # (N, F) band levels
    surfaces: np.ndarray  # (N,) surface names
    names: list[str]  # the surfaces, sorted
    inv: np.ndarray  # (N,) session of each window, 0 .. n_sessions - 1
    s_inv: np.ndarray  # (n_sessions,) surface of each session, an index into names
    w: np.ndarray  # (N,) float32 window weights: every session weighs the same
    v_nominal: np.ndarray  # (n_sessions,) nominal speeds, m/s
    grid: LogGrid  # the spectra's log grid
    kr: tuple[int, int]  # lowest, highest searched shift, bins
    b: tuple[int, int]  # the band the match is scored on, grid bins

    @property
    def n_sessions(self) -> int:
        return self.v_nominal.size


def _training(X, groups, surfaces, names, vnom, sample_rate: float, cfg: OrderTrackConfig):
    """The spectra on a grid spanning every trained speed, and the sessions' bookkeeping."""
    v_lo = cfg.speed_range[0] * vnom.min()
    v_hi = cfg.speed_range[1] * vnom.max()
    grid = LogGrid(*_grid(cfg, sample_rate, v_lo, v_hi), v_lo, v_hi, cfg.du)
    S, feats = spectra(X, sample_rate, cfg, grid.lo_hz, grid.hi_hz)
    kr = (int(np.floor(_bins(cfg, v_lo))), int(np.ceil(_bins(cfg, v_hi))))
    b = band_bins(grid.u, cfg, kr, sample_rate)
    ids, inv, counts = np.unique(groups, return_inverse=True, return_counts=True)
    w = (1.0 / counts[inv]).astype(np.float32)  # every session weighs the same
    v_nominal = np.array([vnom[inv == i][0] for i in range(ids.size)])
    s_inv = np.array([names.index(surfaces[inv == i][0]) for i in range(ids.size)])
    return _Training(S, feats, surfaces, names, inv, s_inv, w, v_nominal, grid, kr, b)


def _surface_template(
    tr: _Training, cfg: OrderTrackConfig, surface: str, v_sess: np.ndarray, own: bool
):
    """Step 2 on one surface: alternate its template and its sessions' speeds.

    Returns:
        ``(T, F, own, members, v)``: the template, the fixed (speed-independent) part, each
        session's own contribution to the template (to judge it out of session; only where
        ``own``, else an empty dict: the fold refits judge it otherwise), the surface's
        sessions and their speeds, m/s (``v_sess`` itself is not changed).
    """
    v_sess = v_sess.copy()
    m = tr.surfaces == surface
    sm, im, wm = tr.S[m], tr.inv[m], tr.w[m]
    members = np.unique(im)
    log_nom = np.log(v_sess[members])
    nom_bins = _bins(cfg, v_sess[im])
    F = np.zeros(sm.shape[1:], np.float32)
    gauge = 0.0  # bins between the nominal and the estimated speed scale
    for _ in range(cfg.n_iter):
        bins = _bins(cfg, v_sess[im])
        T = template(sm - F, bins, wm)
        back = shift(T, -bins)
        np.copyto(back, 0.0, where=np.isnan(back))  # T is finite: NaN is off the grid
        F = ((sm - back) * wm[:, None, None]).sum(0) / wm.sum()
        half = np.log1p(cfg.train_search_mph * MPH / v_sess[im]) / cfg.du
        k, _ = best_shift(sm - F, T, *tr.kr, tr.b, nom_bins + gauge, half)
        vk = cfg.v_ref_mps * np.exp(k * cfg.du)
        est = np.array([np.median(vk[im == i]) for i in members])
        # The shifts fix speeds up to a common factor; pin it so that the mean log
        # ratio to the nominal speed is 0. Trimmed (20 % each side): robust to a
        # stray session, nearly as efficient as the mean for uniform deviations.
        g = trim_mean(log_nom - np.log(est), 0.2)
        v_sess[members] = est * np.exp(g)
        gauge = -g / cfg.du
    # Each session's own contribution to the template, kept to judge the tracker
    # out of session below (a template without the session it is tested on).
    contrib = {}
    if own:
        z = np.nan_to_num(shift(sm - F, _bins(cfg, v_sess[im])))
        contrib = {i: z[im == i].mean(0) for i in members}
    return T, F, contrib, members, v_sess[members]


def _templates(tr: _Training, cfg: OrderTrackConfig, own: bool = True):
    """Step 2 on every surface, in ``names``' order: ``(templates, fixed, own, v_sess)``,
    the last the sessions' speeds, m/s, each on its surface's own scale (``own``: each
    session's contribution, which only the leave-one-out judgement reads)."""
    v_sess = tr.v_nominal.copy()
    templates, fixed, own_all = [], [], []
    for surface in tr.names:
        T, F, own_s, members, v_members = _surface_template(tr, cfg, surface, v_sess, own)
        v_sess[members] = v_members
        templates.append(T)
        fixed.append(F)
        own_all.append(own_s)
    return templates, fixed, own_all, v_sess


def _pool_surfaces(tr: _Training, cfg: OrderTrackConfig, templates: list, v_sess: np.ndarray):
    """Step 2's common scale, one for all surfaces: ``(offset, v_sess)``, offsets in log units.

    One tyre rolls on every surface, so one speed scale serves them all: measure how far
    each surface's template sits from the first's (its gauge error relative to it), then
    pin a single scale on all sessions, which halves the gauge's error against pinning
    each surface on its own half of the nominal column.
    """
    offset = np.zeros(len(tr.names))
    if len(tr.names) > 1:
        half = int(np.ceil(np.log1p(cfg.pool_search) / cfg.du))
        inner = (half + 1, templates[0].shape[1] - half - 1)
        for j in range(1, len(tr.names)):
            k, _ = best_shift(templates[0][None], templates[j], -half, half, inner)
            offset[j] = -k[0] * cfg.du
        common = np.log(v_sess) + offset[tr.s_inv]
        offset += trim_mean(np.log(tr.v_nominal) - common, 0.2)
        v_sess = v_sess * np.exp(offset[tr.s_inv])
    return offset, v_sess


def _surface_classifier(feats: np.ndarray, surfaces: np.ndarray, cfg: OrderTrackConfig):
    """Step 3: the surface from the band levels (standardised, then a logistic regression)."""
    # scikit-learn fits only: a saved tracker predicts with NumPy and SciPy alone (the
    # torch-free runtime serves model.npz without it).
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    clf = make_pipeline(StandardScaler(), LogisticRegression(C=cfg.logistic_c, max_iter=2000))
    clf.fit(feats, surfaces)
    return clf


def _classifier_state(clf, names: list[str]) -> dict[str, np.ndarray]:
    """The classifier as the state's arrays: per surface (in ``names``' order), on raw
    features (the standardisation folded in); two classes as two opposite rows."""
    sc, lr = clf[0], clf[1]
    order = [list(lr.classes_).index(s) for s in names]
    lr_coef = lr.coef_ if lr.coef_.shape[0] > 1 else np.vstack([-lr.coef_, lr.coef_]) / 2
    lr_int = lr.intercept_ if lr.intercept_.size > 1 else np.r_[-lr.intercept_, lr.intercept_] / 2
    return {
        "feat_mean": sc.mean_.astype(float),
        "feat_scale": sc.scale_.astype(float),
        "surf_coef": (lr_coef[order] / sc.scale_).astype(float),
        "surf_intercept": (lr_int[order] - lr_coef[order] @ (sc.mean_ / sc.scale_)),
    }


def _out_of_session_fine(
    tr: _Training,
    cfg: OrderTrackConfig,
    templates: list,
    fixed: list,
    own: list[dict],
    offset: np.ndarray,
    cvp: np.ndarray,
    sigma: float,
):
    """Step 7's fine speed of each window, from outside its session: ``(v_fine, score)``.

    From a template without the session, searched around the coarse speed that a coarse
    model without the session gives (``cvp``, log m/s), as at prediction. With
    ``oos_folds``, the templates are learned again without each fold of sessions
    (:func:`_fold_fine`); else the session's own contribution is taken out of the template
    (leave one session out), which is cheap but optimistic: the other sessions were aligned
    to a template that held it.
    """
    if cfg.oos_folds > 1:
        return _fold_fine(tr, cfg, cvp, sigma)
    S, inv, kr, b = tr.S, tr.inv, tr.kr, tr.b
    v_fine = np.empty(len(S))
    oos_score = np.empty(len(S))
    for j in range(len(tr.names)):
        n_s = len(own[j])
        for i, z_i in own[j].items():
            m = inv == i
            t_loo = (n_s * templates[j] - z_i) / max(n_s - 1, 1)
            k, oos_score[m] = best_shift(
                S[m] - fixed[j],
                t_loo,
                *kr,
                b,
                (cvp[m] - np.log(cfg.v_ref_mps) - offset[j]) / cfg.du,
                cfg.nsig * sigma / cfg.du,
            )
            v_fine[m] = cfg.v_ref_mps * np.exp(k * cfg.du + offset[j])
    return v_fine, oos_score


def session_folds(tr: _Training, k: int) -> np.ndarray:
    """(n_sessions,) fold of each training session, 0 .. k - 1, dealt per surface in a fixed
    shuffled order (at most one fold per session of a surface with fewer than ``k``)."""
    fold = np.empty(tr.n_sessions, int)
    rng = np.random.default_rng(0)
    for j in range(len(tr.names)):
        members = rng.permutation(np.flatnonzero(tr.s_inv == j))
        fold[members] = np.arange(members.size) % k
    return fold


def _fold_fine(tr: _Training, cfg: OrderTrackConfig, cvp: np.ndarray, sigma: float):
    """Step 7's fine speed from templates that never saw the session: ``(v_fine, score)``.

    The sessions are dealt into ``oos_folds`` folds (:func:`session_folds`); for each fold,
    step 2 (templates, fixed parts, the surfaces' common scale, pinned on the other folds'
    nominal speeds) is learned on the other folds alone (the fold's windows weigh 0), and the
    fold's windows are searched against it around their out-of-session coarse speed.
    Leaving one session's contribution out of a template learned with it (the cheap way)
    keeps what the other sessions learned while aligned to a template that held it; the
    folds read each session as a fresh one is read (docs/ordertrack.md, what it changed).
    """
    fold = session_folds(tr, cfg.oos_folds)[tr.inv]
    v_fine = np.empty(len(tr.S))
    oos_score = np.empty(len(tr.S))
    for f in np.unique(fold):
        held = fold == f
        sub = _subset(tr, ~held)
        templates, fixed, _, v_sess = _templates(sub, cfg, own=False)
        offset, v_sess = _pool_surfaces(sub, cfg, templates, v_sess)
        offset = offset + pin_scale(sub.v_nominal, v_sess, n_boot=0)["log_factor"]
        for j in range(len(tr.names)):
            m = held & (tr.surfaces == tr.names[j])
            if not m.any():
                continue
            k, oos_score[m] = best_shift(
                tr.S[m] - fixed[j],
                templates[j],
                *tr.kr,
                tr.b,
                (cvp[m] - np.log(cfg.v_ref_mps) - offset[j]) / cfg.du,
                cfg.nsig * sigma / cfg.du,
            )
            v_fine[m] = cfg.v_ref_mps * np.exp(k * cfg.du + offset[j])
    return v_fine, oos_score


def _subset(tr: _Training, rows: np.ndarray) -> _Training:
    """The training windows ``rows`` (a mask) as a training set of their own: their
    sessions renumbered, every surface kept (each fold leaves sessions of every surface)."""
    ids, inv = np.unique(tr.inv[rows], return_inverse=True)
    return replace(
        tr,
        S=tr.S[rows],
        feats=tr.feats[rows],
        surfaces=tr.surfaces[rows],
        inv=inv,
        s_inv=tr.s_inv[ids],
        w=tr.w[rows],
        v_nominal=tr.v_nominal[ids],
    )


def _choose_speeds(
    tr: _Training,
    cfg: OrderTrackConfig,
    y: np.ndarray,
    v_fine: np.ndarray,
    v_coarse: np.ndarray,
    v_sess: np.ndarray,
):
    """Steps 6 and 7: per surface, the fine or the coarse speed, and the distance fit on it.

    Returns:
        ``(coef, use_coarse, oos)``: each surface's distance coefficients, whether it
        falls back to the coarse speed, and both speeds' out-of-session errors.
    """
    inv, s_inv = tr.inv, tr.s_inv
    y_sess = np.array([y[inv == i][0] for i in range(tr.n_sessions)])
    coef, use_coarse, oos = [], [], {}
    v_coarse_sess = np.array([v_coarse[inv == i].mean() for i in range(tr.n_sessions)])
    for surface in tr.names:
        m = tr.surfaces == surface
        pick, c, oos[surface] = choose_speed(
            {"fine": (v_fine[m], v_sess), "coarse": (v_coarse[m], v_coarse_sess)},
            y[m],
            inv[m],
            y_sess,
            cfg.fallback_z,
        )
        coef.append(c)
        use_coarse.append(pick == "coarse")
    if cfg.shared_lag and len(tr.names) > 1:
        # One brake lag for all surfaces (speedsource.distance_fit_shared), on the speed
        # each surface was just given.
        v_pick = np.where(np.array(use_coarse)[s_inv], v_coarse_sess, v_sess)
        coef = list(distance_fit_shared(v_pick, y_sess, s_inv, len(tr.names)))
    return coef, use_coarse, oos


def _rolling_floor(X: np.ndarray) -> np.ndarray:
    """The vehicle check's standing test, ``(1,)`` g: a share of the windows' median rolling
    level, on the samples every window holds at its end (a context tracker's windows begin
    with NaN where the span held none; the test reads a window, not its context)."""
    held = max(1, int(np.isfinite(X[:, 0, :])[:, ::-1].cumprod(-1).sum(-1).min()))
    return np.array([ROLLING_FRACTION * np.median(rolling_level(X[..., -held:]))])


def fit_state(
    X: np.ndarray,
    y: np.ndarray,
    groups: np.ndarray,
    surfaces: np.ndarray,
    nominal_speed_mps: np.ndarray,
    sample_rate: float,
    cfg: OrderTrackConfig,
) -> TrackerFit:
    """Learn the tracker from training windows.

    Args:
        X: (N, 3, L) windows in g.
        y: (N,) braking distance of each window's session, ft.
        groups: (N,) session id of each window.
        surfaces: (N,) surface name of each window.
        nominal_speed_mps: (N,) the session's nominal (target) speed, m/s; a weak label.
        sample_rate: Hz of the windows.
        cfg: the settings.

    Raises:
        InputError: one surface only, or fewer than two sessions of a surface.
    """
    groups = np.asarray(groups)
    surfaces = np.asarray(surfaces).astype(str)
    vnom = np.asarray(nominal_speed_mps, float)
    y = np.asarray(y, float)
    X = np.asarray(X)
    names = _check_training(X, y, groups, surfaces)
    tr = _training(X, groups, surfaces, names, vnom, sample_rate, cfg)
    templates, fixed, own, v_sess = _templates(tr, cfg, own=cfg.oos_folds <= 1)
    offset, v_sess = _pool_surfaces(tr, cfg, templates, v_sess)
    inv, s_inv, kr, b = tr.inv, tr.s_inv, tr.kr, tr.b
    if cfg.read_fit:  # fit on the speeds prediction reads (match.read_back)
        vr = read_back(tr.S, fixed, templates, offset, s_inv[inv], v_sess[inv], kr, b, cfg)
        v_sess = np.array([np.median(vr[inv == i]) for i in range(tr.n_sessions)])
    # The common scale, pinned on the speeds prediction reads by the nominal column's
    # error location (scale.pin_scale), its standard error stated (``scale_se``). The
    # distance fit below absorbs it; only the speed read-out carries it.
    scale_fit = pin_scale(tr.v_nominal, v_sess)
    offset, v_sess = offset + scale_fit["log_factor"], v_sess * np.exp(scale_fit["log_factor"])

    clf = _surface_classifier(tr.feats, surfaces, cfg)
    sc = clf[0]
    cvp, sigma, coarse = fit_coarse(tr.feats, np.log(v_sess[inv]), groups, cfg, sc.mean_, sc.scale_)
    # Which speed to trust, per surface, judged out of session on the training data: the
    # fine speed against the coarse speed alone. Where the rolling tones are gone (a quiet
    # tread), the fine search locks onto noise and the coarse speed wins: the tracker
    # falls back.
    v_coarse = np.exp(cvp)
    v_fine, oos_score = _out_of_session_fine(tr, cfg, templates, fixed, own, offset, cvp, sigma)
    coef, use_coarse, oos = _choose_speeds(tr, cfg, y, v_fine, v_coarse, v_sess)
    # What the tracker reads off each training window from outside its session (the speed
    # it would give there): an honest input for a fusion with a measured speed.
    oos_speed = np.where(np.array(use_coarse)[s_inv[inv]], v_coarse, v_fine)

    state = TrackerState(
        grid=tr.grid,
        band_bins=np.array(b, np.int64),
        shift_range=np.array(kr, np.int64),
        templates=np.stack(templates),
        fixed=np.stack(fixed),
        **_classifier_state(clf, names),
        **coarse,
        speed_sigma=np.array([sigma]),
        dist_coef=np.stack(coef),
        surface_offset=offset,
        use_coarse=np.array(use_coarse, bool),
        train_speed_range=np.array([v_sess.min(), v_sess.max()]),
        scale_se=np.array([scale_fit["se"]]),
        # the vehicle check's standing test on a stream (vehicle_check.steady_windows)
        rolling_floor_g=_rolling_floor(X),
        score_floor=np.array(
            [np.quantile(oos_score[surfaces == sf], cfg.ood_quantile) for sf in names]
        ),
    )
    return TrackerFit(names, state, scale_fit, oos, oos_speed)
