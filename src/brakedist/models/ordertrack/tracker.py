"""``ordertrack``: read the exact speed off a window by order tracking, then the physics.

Everything that rolls with the wheel (the tyre's tread-pitch comb, tining, the wheel-rate
harmonics) sits at a frequency proportional to the speed, so on a log-frequency axis the
spectrum of a window at speed ``v`` is a template shifted by ``log(v / v_ref)``, plus parts
that do not move (body and glazing modes, the tyre-cavity line). The model:

1. **Spectrum.** A Hann-windowed, zero-padded power spectrum of each axis, resampled onto a
   log-frequency grid (``du`` natural-log units a bin, 0.1 % of frequency), log-compressed,
   whitened (a moving mean over +-``smooth`` in log-frequency removed, unit variance).
2. **Template, per surface** (fit). Start every training session at its nominal speed (the
   ``speed_mph`` column of data_entry.csv: a weak label, +-2 mph), then alternate: the
   speed-scaled template is the mean of the windows shifted to ``v_ref``; the fixed part is
   the mean of what is left in absolute frequency; each window's speed is the shift that
   best correlates it with the template (parabolic sub-bin peak); a session's speed is the
   median over its windows; the common scale (which the shifts cannot see) is pinned by
   the nominal column (``nominal_scale``: its errors' location). truth.csv is never read.
3. **Surface** from a logistic regression on 48 log-spaced band levels per axis.
4. **Coarse speed** from the same band levels: the nearest training windows' speeds
   (``coarse_speed``); its out-of-session spread ``sigma`` (grouped 5-fold) bounds the
   search of step 5, so the fine estimate cannot land on a far, wrong peak (engine orders
   and fixed modes make them).
5. **Fine speed**: the best shift within +-``nsig`` sigma of the coarse speed; where that
   match is weak, a second search within +-``research_nsig`` sigma (``ordertrack_match``).
6. **Distance**: ``d = a v + b v^2`` fitted on the training sessions' estimated speeds,
   ``b = 1 / (2 mu g)`` per surface and ``a`` (the brake lag plus half the rise, which do
   not depend on the road) one for all (``shared_lag``); the speeds are the training
   windows read back by the final templates, as prediction reads (``read_fit``).
7. **Fallback**: per surface, the fine speed (a template without the session, searched
   around an out-of-session coarse speed) and the coarse speed alone are each judged by the
   distance error they give on the training sessions; where the coarse one wins by over
   ``fallback_z`` paired standard errors (tones too weak to track: ``speedsource``), that
   surface uses it, and its predictions carry a ``fallback`` flag.

Nothing here uses torch; the fitted state is a handful of arrays (saved with
``numpy.savez`` without pickle, and JSON), and prediction needs NumPy and SciPy only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.fft import next_fast_len
from scipy.stats import trim_mean

from brakedist.data.contract import PAPER_LENGTH
from brakedist.errors import InputError
from brakedist.models.ordertrack.coarse import coarse_log_speed, fit_coarse
from brakedist.models.ordertrack.config import OrderTrackConfig
from brakedist.models.ordertrack.file import read_tracker, save_tracker
from brakedist.models.ordertrack.fusion import SpeedFusion
from brakedist.models.ordertrack.logspec import best_shift, shift, spectra, template
from brakedist.models.ordertrack.match import match_speed, read_back
from brakedist.models.ordertrack.scale import pin_scale
from brakedist.models.ordertrack.speedsource import choose_speed, distance_fit_shared
from brakedist.models.ordertrack.vehicle_check import ROLLING_FRACTION, rolling_level
from brakedist.units import MPH

__all__ = ["MPH", "OrderTrackConfig", "OrderTracker"]


class OrderTracker:
    """Speed by order tracking, surface by band levels, distance by a per-surface fit.

    Args:
        sample_rate: Hz of the windows.
        config: settings (default: :class:`OrderTrackConfig`).
    """

    def __init__(self, sample_rate: float = 25_000.0, config: OrderTrackConfig | None = None):
        self.sample_rate = float(sample_rate)
        self.config = config or OrderTrackConfig()
        self.state: dict[str, np.ndarray] | None = None
        self.surfaces: list[str] = []
        self.speed_fusion: SpeedFusion | None = None  # ordertrack+speed, where fitted
        self.out_of_session_speed_mps: np.ndarray | None = None  # set by fit
        self.scale_fit: dict | None = None  # nominal_scale.pin_scale's result, set by fit

    # -- geometry of the grid ----------------------------------------------------------
    def _grid(self, v_lo: float, v_hi: float) -> tuple[float, float]:
        r = v_hi / v_lo
        hi = min(self.config.band_hz[1] * r * 1.03, 0.45 * self.sample_rate)
        return self.config.band_hz[0] / r * 0.97, hi

    def _bins(self, v: np.ndarray) -> np.ndarray:
        return np.log(np.asarray(v) / self.config.v_ref_mps) / self.config.du

    def fit(
        self,
        X: np.ndarray,
        y: np.ndarray,
        groups: np.ndarray,
        surfaces: np.ndarray,
        nominal_speed_mps: np.ndarray,
    ) -> OrderTracker:
        """Learn templates, classifiers and the distance fit from training windows.

        Args:
            X: (N, 3, L) windows in g.
            y: (N,) braking distance of each window's session, ft.
            groups: (N,) session id of each window.
            surfaces: (N,) surface name of each window.
            nominal_speed_mps: (N,) the session's nominal (target) speed, m/s; a weak label.

        Returns:
            self.

        Raises:
            InputError: fewer than two sessions of a surface, or one surface only.
        """
        # scikit-learn fits only: a saved tracker predicts with NumPy and SciPy alone (the
        # torch-free runtime serves model.npz without it).
        from sklearn.linear_model import LogisticRegression
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler

        cfg = self.config
        groups = np.asarray(groups)
        surfaces = np.asarray(surfaces).astype(str)
        vnom = np.asarray(nominal_speed_mps, float)
        y = np.asarray(y, float)
        self.surfaces = sorted(set(surfaces.tolist()))
        for s in self.surfaces:
            if np.unique(groups[surfaces == s]).size < 2:
                raise InputError(f"ordertrack needs at least two training sessions on {s}")
        v_lo = cfg.speed_range[0] * vnom.min()
        v_hi = cfg.speed_range[1] * vnom.max()
        lo, hi = self._grid(v_lo, v_hi)
        S, feats = spectra(X, self.sample_rate, cfg, lo, hi)
        u = np.arange(np.log(lo), np.log(hi), cfg.du)
        b = (
            int(np.searchsorted(u, np.log(cfg.band_hz[0]))),
            int(np.searchsorted(u, np.log(cfg.band_hz[1]))),
        )
        kr = (int(np.floor(self._bins(v_lo))), int(np.ceil(self._bins(v_hi))))
        ids, inv, counts = np.unique(groups, return_inverse=True, return_counts=True)
        w = (1.0 / counts[inv]).astype(np.float32)  # every session weighs the same
        v_sess = np.array([vnom[inv == i][0] for i in range(ids.size)])
        v_nominal = v_sess.copy()
        templates, fixed, own = [], [], []
        for surface in self.surfaces:
            m = surfaces == surface
            sm, im = S[m], inv[m]
            members = np.unique(im)
            log_nom = np.log(v_sess[members])
            nom_bins = self._bins(v_sess[im])
            F = np.zeros(sm.shape[1:], np.float32)
            gauge = 0.0  # bins between the nominal and the estimated speed scale
            for _ in range(cfg.n_iter):
                bins = self._bins(v_sess[im])
                T = template(sm - F, bins, w[m])
                back = shift(np.broadcast_to(T, sm.shape).copy(), -bins)
                F = ((sm - np.nan_to_num(back)) * w[m][:, None, None]).sum(0) / w[m].sum()
                half = np.log1p(cfg.train_search_mph * MPH / v_sess[im]) / cfg.du
                k, _ = best_shift(sm - F, T, *kr, b, nom_bins + gauge, half)
                vk = cfg.v_ref_mps * np.exp(k * cfg.du)
                est = np.array([np.median(vk[im == i]) for i in members])
                # The shifts fix speeds up to a common factor; pin it so that the mean log
                # ratio to the nominal speed is 0. Trimmed (20 % each side): robust to a
                # stray session, nearly as efficient as the mean for uniform deviations.
                g = trim_mean(log_nom - np.log(est), 0.2)
                v_sess[members] = est * np.exp(g)
                gauge = -g / cfg.du
            templates.append(T)
            fixed.append(F)
            # Each session's own contribution to the template, kept to judge the tracker
            # out of session below (a template without the session it is tested on).
            z = np.nan_to_num(shift(sm - F, self._bins(v_sess[im])))
            own.append({i: z[im == i].mean(0) for i in members})
        # One tyre rolls on every surface, so one speed scale serves them all: measure how
        # far each surface's template sits from the first's (its gauge error relative to
        # it), then pin a single scale on all sessions, which halves the gauge's error
        # against pinning each surface on its own half of the nominal column.
        offset = np.zeros(len(self.surfaces))
        s_inv = np.array([self.surfaces.index(surfaces[inv == i][0]) for i in range(ids.size)])
        if len(self.surfaces) > 1:
            half = int(np.ceil(np.log1p(cfg.pool_search) / cfg.du))
            inner = (half + 1, templates[0].shape[1] - half - 1)
            for j in range(1, len(self.surfaces)):
                k, _ = best_shift(templates[0][None], templates[j], -half, half, inner)
                offset[j] = -k[0] * cfg.du
            common = np.log(v_sess) + offset[s_inv]
            offset += trim_mean(np.log(v_nominal) - common, 0.2)
            v_sess = v_sess * np.exp(offset[s_inv])
        if cfg.read_fit:  # fit on the speeds prediction reads (ordertrack_match.read_back)
            vr = read_back(S, fixed, templates, offset, s_inv[inv], v_sess[inv], kr, b, cfg)
            v_sess = np.array([np.median(vr[inv == i]) for i in range(ids.size)])
        # The common scale, pinned on the speeds prediction reads by the nominal column's
        # error location (nominal_scale), its standard error stated (``scale_se``). The
        # distance fit below absorbs it; only the speed read-out carries it.
        self.scale_fit = sf = pin_scale(v_nominal, v_sess)
        offset, v_sess = offset + sf["log_factor"], v_sess * np.exp(sf["log_factor"])

        clf = make_pipeline(StandardScaler(), LogisticRegression(C=cfg.logistic_c, max_iter=2000))
        clf.fit(feats, surfaces)
        sc = clf[0]
        cvp, sigma, coarse = fit_coarse(
            feats, np.log(v_sess[inv]), groups, cfg, sc.mean_, sc.scale_
        )

        # Which speed to trust, per surface, judged out of session on the training data:
        # the fine speed from a template without the session, searched around the coarse
        # speed that a coarse model without the session gives (as at prediction), against that
        # coarse speed alone. Where the rolling tones are gone (a quiet tread), the fine
        # search locks onto noise and the coarse speed wins: the tracker falls back.
        y_sess = np.array([y[inv == i][0] for i in range(ids.size)])
        v_coarse = np.exp(cvp)
        v_fine = np.empty(len(y))
        oos_score = np.empty(len(y))
        for j in range(len(self.surfaces)):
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
        coef, use_coarse, oos = [], [], {}
        v_coarse_sess = np.array([v_coarse[inv == i].mean() for i in range(ids.size)])
        for surface in self.surfaces:
            m = surfaces == surface
            pick, c, oos[surface] = choose_speed(
                {"fine": (v_fine[m], v_sess), "coarse": (v_coarse[m], v_coarse_sess)},
                y[m],
                inv[m],
                y_sess,
                cfg.fallback_z,
            )
            coef.append(c)
            use_coarse.append(pick == "coarse")
        if cfg.shared_lag and len(self.surfaces) > 1:
            # One brake lag for all surfaces (speedsource.distance_fit_shared), on the speed
            # each surface was just given.
            v_pick = np.where(np.array(use_coarse)[s_inv], v_coarse_sess, v_sess)
            coef = list(distance_fit_shared(v_pick, y_sess, s_inv, len(self.surfaces)))
        self.out_of_session_mae_ft = oos
        # What the tracker reads off each training window from outside its session (the speed
        # it would give there): an honest input for a fusion with a measured speed.
        self.out_of_session_speed_mps = np.where(np.array(use_coarse)[s_inv[inv]], v_coarse, v_fine)

        lr = clf[1]
        order = [list(lr.classes_).index(s) for s in self.surfaces]
        lr_coef = lr.coef_ if lr.coef_.shape[0] > 1 else np.vstack([-lr.coef_, lr.coef_]) / 2
        lr_int = (
            lr.intercept_ if lr.intercept_.size > 1 else np.r_[-lr.intercept_, lr.intercept_] / 2
        )
        self.state = {
            "grid": np.array([lo, hi, v_lo, v_hi], float),
            "band_bins": np.array(b, np.int64),
            "shift_range": np.array(kr, np.int64),
            "templates": np.stack(templates),
            "fixed": np.stack(fixed),
            "feat_mean": sc.mean_.astype(float),
            "feat_scale": sc.scale_.astype(float),
            "surf_coef": (lr_coef[order] / sc.scale_).astype(float),
            "surf_intercept": (lr_int[order] - lr_coef[order] @ (sc.mean_ / sc.scale_)),
            **coarse,
            "speed_sigma": np.array([sigma]),
            "dist_coef": np.stack(coef),
            "surface_offset": offset,
            "use_coarse": np.array(use_coarse, bool),
            "train_speed_range": np.array([v_sess.min(), v_sess.max()]),
            "scale_se": np.array([sf["se"]]),
            # the vehicle check's standing test on a stream (vehicle_check.steady_windows)
            "rolling_floor_g": np.array([ROLLING_FRACTION * np.median(rolling_level(X))]),
            "score_floor": np.array(
                [np.quantile(oos_score[surfaces == sf], cfg.ood_quantile) for sf in self.surfaces]
            ),
        }
        return self

    def predict_details(self, X: np.ndarray) -> dict[str, np.ndarray]:
        """Distance, speed, surface and the coarse speed of each window.

        Args:
            X: (N, 3, L) windows in g.

        Returns:
            ``distance_ft``, ``speed_mps``, ``surface``, ``coarse_speed_mps``, ``score``,
            ``ood`` (True where the template match is weaker than the training windows'
            ``ood_quantile`` or the fine speed sits at its search's edge: tones unlike the
            learned ones) and ``fallback`` (True where the coarse speed is used: the
            surface's fine speed lost to it at fit time, or the window is ``ood``);
            ``coarse_distance_ft``: the distance at the coarse speed (what falling back gives).
        """
        if self.state is None:
            raise InputError("ordertrack: predict before fit")
        st, cfg = self.state, self.config
        lo, hi = st["grid"][:2]
        keys = (
            "distance_ft",
            "speed_mps",
            "surface",
            "coarse_speed_mps",
            "score",
            "ood",
            "fallback",
            "coarse_distance_ft",
        )
        out = {k: [] for k in keys}
        for s in range(0, len(X), 512):  # bounded memory for any number of windows
            S, feats = spectra(np.asarray(X[s : s + 512]), self.sample_rate, cfg, lo, hi)
            pick = np.argmax(feats @ st["surf_coef"].T + st["surf_intercept"], 1)
            lc = coarse_log_speed(st, feats, cfg)
            v, score, ood = match_speed(S, st, cfg, pick, lc)
            fallback = st["use_coarse"][pick] | ood
            v = np.where(fallback, np.exp(lc), v)
            a, b = st["dist_coef"][pick].T
            out["distance_ft"].append(a * v + b * v * v)
            out["coarse_distance_ft"].append(a * np.exp(lc) + b * np.exp(2 * lc))
            out["speed_mps"].append(v)
            out["surface"].append(np.asarray(self.surfaces)[pick])
            out["coarse_speed_mps"].append(np.exp(lc))
            out["fallback"].append(fallback)
            out["ood"].append(ood)
            out["score"].append(score)
        return {k: np.concatenate(v) if v else np.zeros(0) for k, v in out.items()}

    @property
    def scale_se(self) -> float | None:
        """Standard error of the speed scale pinned by the nominal column, log units.

        The shifts give speeds up to one common factor, set by the training sessions' nominal
        column (:func:`~brakedist.models.ordertrack.scale.pin_scale`: the location of the
        column's errors, their shape fitted), its error the bootstrap standard error of that
        location. Every speed this tracker reads carries it; the distances do not (their fit
        was made on the same scale). None for an unfitted tracker or an older file.
        """
        if self.state is None or "scale_se" not in self.state:
            return None
        return float(self.state["scale_se"][0])

    def macs_per_window(self, length: int = PAPER_LENGTH) -> dict[str, int]:
        """Multiply-adds for one window, counted as the registry counts the CNNs' (products).

        Args:
            length: window length, samples.

        Returns:
            ``correlation`` (the template match over every shift, 3 axes, by FFT as
            ``shift_scores`` does it: 3 forward, 1 inverse, ``n log2 n`` each, and the complex
            products), ``regressions`` (surface and coarse speed), ``fft`` (``n log2 n`` per
            axis for the spectrum, which the CNN counts leave out) and ``total``; not in the
            total: ``agree_extra``, what a window still weak after the second search (3-9 %
            of a fresh set's windows) costs on top, matched against every other surface's
            template, and ``shift_by_shift``, the correlation summed shift by shift.
        """
        if self.state is None:
            raise InputError("ordertrack: not fitted")
        st = self.state
        n_shift = int(st["shift_range"][1] - st["shift_range"][0] + 1)
        # nearest neighbours: a distance to every training window; ridge: one product each
        coarse_size = st["coarse_feats"].size if self.config.coarse_k > 0 else st["speed_coef"].size
        band = int(st["band_bins"][1] - st["band_bins"][0])
        nfft = max(self.config.n_fft, 1 << int(np.ceil(np.log2(length))))
        n_u = np.arange(np.log(st["grid"][0]), np.log(st["grid"][1]), self.config.du).size
        nc = next_fast_len(n_u, real=True)
        out = {
            "correlation": int(4 * nc * np.log2(nc) + 3 * 4 * (nc // 2 + 1)),
            "regressions": int(st["surf_coef"].size + coarse_size),
            "fft": int(3 * nfft * np.log2(nfft)),
        }
        out["total"] = sum(out.values())
        out["agree_extra"] = out["correlation"] * (len(st["templates"]) - 1)
        out["shift_by_shift"] = 3 * n_shift * band
        return out

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Braking distance (ft) of each of (N, 3, L) windows in g."""
        return self.predict_details(X)["distance_ft"]

    def save(self, path: str | Path) -> None:
        """Write the fitted state to ``path`` as ``.npz`` (no pickle), its settings as JSON."""
        save_tracker(self, path)

    @classmethod
    def load(cls, path: str | Path) -> OrderTracker:
        """Read a tracker written by :meth:`save` (never unpickles).

        Args:
            path: the ``.npz`` file.

        Raises:
            InputError: not a readable ordertrack file.
        """
        meta, cfg, state = read_tracker(path)
        tracker = cls(meta["sample_rate"], cfg)
        tracker.surfaces = list(meta["surfaces"])
        tracker.state = state
        if "speed_fusion" in meta:
            tracker.speed_fusion = SpeedFusion.from_dict(meta["speed_fusion"])
        return tracker
