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
   the nominal column (``scale``: its errors' location). truth.csv is never read.
3. **Surface** from a logistic regression on 48 log-spaced band levels per axis.
4. **Coarse speed** from the same band levels: the nearest training windows' speeds
   (``coarse``); its out-of-session spread ``sigma`` (grouped 5-fold) bounds the
   search of step 5, so the fine estimate cannot land on a far, wrong peak (engine orders
   and fixed modes make them).
5. **Fine speed**: the best shift within +-``nsig`` sigma of the coarse speed; where that
   match is weak, a second search within +-``research_nsig`` sigma (``match``).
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

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.fft import next_fast_len

from brakedist.data.layout import PAPER_LENGTH
from brakedist.errors import InputError
from brakedist.models.contract import WindowMeta
from brakedist.models.ordertrack.coarse import coarse_log_speed
from brakedist.models.ordertrack.config import OrderTrackConfig
from brakedist.models.ordertrack.context import (
    context_config,
    context_floor,
    floor_scale,
    held_samples,
    interleave,
)
from brakedist.models.ordertrack.file import read_tracker, save_tracker
from brakedist.models.ordertrack.fit import TrackerFit, fit_state, window_band
from brakedist.models.ordertrack.fusion import SpeedFusion
from brakedist.models.ordertrack.logspec import spectra
from brakedist.models.ordertrack.match import match_speed
from brakedist.models.ordertrack.state import TrackerState
from brakedist.units import MPH

__all__ = ["MIN_LENGTH", "MPH", "OrderTrackConfig", "OrderTracker", "model_flags"]

#: The shortest window the tracker reads, samples at 25 kHz: 512 samples hold three periods
#: of the lowest frequency of the band the match is scored on (``band_hz``, 150 Hz). It is a
#: duration (20 ms): at another rate the registry scales it (``registry.min_length_at``).
MIN_LENGTH = 512


def model_flags(det: dict, vehicle: np.ndarray | None = None) -> list[list[str]]:
    """The tracker's own flags per window, from :meth:`OrderTracker.predict_details`.

    ``fallback``: the coarse speed is used (an ``ood_tones`` window, a surface whose tones
    were too weak to track in training, or ``vehicle``); ``ood_tones``: the rolling tones are
    unlike the learned ones; ``vehicle``: the vehicle check says refit (a stream's, given
    here); ``short_context`` (``ordertrack+context``): under ``context_read_s`` of signal
    before the window, read as the quarter-second tracker reads it.

    Args:
        det: ``predict_details``' output.
        vehicle: (N,) where the vehicle check says refit (None: no check).
    """
    n = len(det["fallback"])
    moved = np.zeros(n, bool) if vehicle is None else np.asarray(vehicle, bool)
    src = det.get("speed_source")
    short = np.zeros(n, bool) if src is None else np.asarray(src) == "window"
    on = np.stack([np.asarray(det["fallback"]) | moved, det["ood"], moved, short], 1).tolist()
    names = ("fallback", "ood_tones", "vehicle", "short_context")
    return [[f for f, o in zip(names, r, strict=True) if o] for r in on]


class OrderTracker:
    """Speed by order tracking, surface by band levels, distance by a per-surface fit.

    Args:
        sample_rate: Hz of the windows.
        config: settings (default: :class:`OrderTrackConfig`).
        name: ``ordertrack``, ``ordertrack+speed``, which predicts only with a measured
            speed (its distances are the blend's), or ``ordertrack+context``, which reads each
            window with ``config.context_s`` of context before it
            (:mod:`brakedist.models.ordertrack.context`).

    What it predicts with is ``state`` (:class:`~.state.TrackerState`), ``surfaces``,
    ``config``, ``window_length``, ``speed_fusion`` and ``context``: all of it in the model
    file, so a loaded tracker predicts as the fitted one did. ``fit_report``
    (:class:`~.fit.TrackerFit`) is what the last fit found about its training windows besides
    (the scale pin's details, the out-of-session speeds and errors): a fit's output, never
    saved, None on a loaded tracker.
    """

    def __init__(
        self,
        sample_rate: float = 25_000.0,
        config: OrderTrackConfig | None = None,
        name: str = "ordertrack",
    ):
        self.sample_rate = float(sample_rate)
        self.config = config or OrderTrackConfig()
        self.name = name
        self.window_length: int | None = None  # samples; set by fit, saved in the file
        self.state: TrackerState | None = None
        self.surfaces: list[str] = []
        self.speed_fusion: SpeedFusion | None = None  # ordertrack+speed, where fitted
        self.fit_report: TrackerFit | None = None  # set by fit, not saved
        self.context: OrderTracker | None = None  # the context's tracker, where context_s > 0

    @property
    def context_samples(self) -> int:
        """Samples of context the input holds before each window (0: the window alone): the
        input contract is windows of ``context_samples + window_length`` samples."""
        return int(round(self.config.context_s * self.sample_rate))

    def fit(self, X: np.ndarray, y: np.ndarray, meta: WindowMeta) -> OrderTracker:
        """Learn templates, classifiers and the distance fit from training windows.

        The model contract's fit (:mod:`brakedist.models.contract`): where ``meta`` holds a
        measured speed for every window, ``ordertrack+speed``'s blend with it
        (``speed_fusion``) is fitted too.

        Args:
            X: (N, 3, L) windows in g.
            y: (N,) braking distance of each window's session, ft.
            meta: each window's ``groups`` (session), ``surface`` and ``speed_mph`` (the
                session's nominal speed, a weak label); ``measured_speed_mph`` optional.

        Returns:
            self.

        Raises:
            InputError: missing metadata, one surface only, or fewer than two sessions of
                a surface.
        """
        meta.require(("groups", "surface", "speed_mph"), "ordertrack")
        X = np.asarray(X)
        c = self.context_samples
        # The band this rate allows (``band_span_min``), recorded as the one fitted on.
        self.config = replace(self.config, band_hz=window_band(self.config, self.sample_rate))
        try:
            self._fit_tracker(X[..., c:], y, meta.groups, meta.surface, meta.speed_mph * MPH)
        except InputError as err:
            if not c or "band" not in err.message:
                raise
            # At a rate whose Nyquist cuts the window tracker's band (500 Hz), the windows
            # without context are read on the context's band instead.
            before = self.config
            self.config = replace(before, band_hz=tuple(before.context_band_hz))
            try:
                self._fit_tracker(X[..., c:], y, meta.groups, meta.surface, meta.speed_mph * MPH)
            except InputError:
                self.config = before  # a failed fit leaves the settings as they were
                raise
        self.window_length = int(np.shape(X)[-1]) - c
        self.context = self._fit_context(X, y, meta) if c else None
        self.speed_fusion = None
        if meta.measured_speed_mph is not None:
            # ordertrack+speed on what the tracker reads off each training window from
            # outside its session (``out_of_session_speed_mps``): an honest input.
            self.speed_fusion = SpeedFusion().fit(
                self.fit_report.out_of_session_speed_mps,
                meta.measured_speed_mph * MPH,
                y,
                meta.groups,
                meta.surface,
            )
        return self

    def _fit_tracker(
        self,
        X: np.ndarray,
        y: np.ndarray,
        groups: np.ndarray,
        surfaces: np.ndarray,
        nominal_speed_mps: np.ndarray,
    ) -> None:
        """fit's tracker: ``nominal_speed_mps`` in m/s (:func:`.fit.fit_state`)."""
        res = fit_state(X, y, groups, surfaces, nominal_speed_mps, self.sample_rate, self.config)
        self.surfaces, self.state, self.fit_report = res.surfaces, res.state, res

    def _fit_context(self, X: np.ndarray, y: np.ndarray, meta: WindowMeta) -> OrderTracker:
        """The context's tracker, on the training windows that hold ``context_min_s`` of it.

        Raises:
            InputError: a surface with fewer than two sessions that hold that much context.
        """
        need = self.window_length + self.config.context_min_s * self.sample_rate
        held = held_samples(X)
        rows = held >= need
        sub = OrderTracker(self.sample_rate, context_config(self.config))
        try:
            sub._fit_tracker(
                X[rows], np.asarray(y)[rows], meta.groups[rows], meta.surface[rows],
                meta.speed_mph[rows] * MPH,
            )  # fmt: skip
        except InputError as err:
            raise InputError(
                f"ordertrack+context: on the windows with {self.config.context_min_s:g} s of "
                f"context: {err.message}"
            ) from None
        sub.window_length = int(X.shape[-1])
        # The floor by the signal a window holds (context.context_floor), from the training
        # windows the context tracker reads, its own and those with less context.
        fs = self.sample_rate
        read = np.flatnonzero(held >= self.window_length + self.config.context_read_s * fs)
        if not read.size:  # no window holds enough to be read with its context
            return sub
        ratio = np.concatenate(
            [r[1] / sub.state.score_floor[r[0]] for r in sub._reads(X, read)]
        )  # fmt: skip
        floor = context_floor(ratio, held[read] / fs, self.window_length / fs, need / fs)
        sub.state = replace(sub.state, floor_context=floor)
        return sub

    def predict_details(self, X: np.ndarray) -> dict[str, np.ndarray]:
        """Distance, speed, surface and the coarse speed of each window.

        With a context (``context_s`` > 0), each window with at least ``context_read_s`` of
        it is read by the context's tracker, the others by the window's; ``speed_source`` says
        which (``context`` or ``window``) and ``context_s`` how much context the window had.

        Args:
            X: (N, 3, L) windows in g; with a context, (N, 3, C + L), the ``C`` context
                samples first, NaN where there were none.

        Returns:
            ``distance_ft``, ``speed_mps``, ``surface``, ``coarse_speed_mps``, ``score``,
            ``ood`` (True where the template match is weaker than the training windows'
            ``ood_quantile`` or the fine speed sits at its search's edge: tones unlike the
            learned ones; the context tracker's floor follows the signal a window holds,
            ``floor_context``) and ``fallback`` (True where the coarse speed is used: the
            surface's fine speed lost to it at fit time, or the window is ``ood``);
            ``coarse_distance_ft``: the distance at the coarse speed (what falling back gives).
        """
        if self.state is None:
            raise InputError("ordertrack: predict before fit")
        c = self.context_samples
        if not c:
            return self._details(X)
        X = np.asarray(X)
        if X.ndim != 3 or X.shape[-1] != c + self.window_length:
            raise InputError(
                f"{self.name}: windows of {c} context samples and {self.window_length} samples "
                f"({c + self.window_length}), got shape {X.shape}"
            )
        held = np.maximum(held_samples(X) - self.window_length, 0)
        use = (held >= self.config.context_read_s * self.sample_rate) & (self.context is not None)
        # Each window is read by one tracker only: the other's work on it would be discarded
        # (the context tracker reads about 92 % of a span's windows).
        det = interleave(
            use,
            self.context._details(X[use]) if use.any() else None,
            self._details(X[~use][..., c:]) if not use.all() or not use.size else None,
        )
        det["context_s"] = held / self.sample_rate
        det["speed_source"] = np.where(use, "context", "window")
        return det

    def _details(self, X: np.ndarray) -> dict[str, np.ndarray]:
        """:meth:`predict_details` of windows without context (or a context tracker's of
        windows with theirs)."""
        st = self.state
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
        for pick, score, lc, v, ood in self._reads(X):
            fallback = st.use_coarse[pick] | ood
            v = np.where(fallback, np.exp(lc), v)
            a, b = st.dist_coef[pick].T
            out["distance_ft"].append(a * v + b * v * v)
            out["coarse_distance_ft"].append(a * np.exp(lc) + b * np.exp(2 * lc))
            out["speed_mps"].append(v)
            out["surface"].append(np.asarray(self.surfaces)[pick])
            out["coarse_speed_mps"].append(np.exp(lc))
            out["fallback"].append(fallback)
            out["ood"].append(ood)
            out["score"].append(score)
        return {k: np.concatenate(v) if v else np.zeros(0) for k, v in out.items()}

    def _reads(self, X: np.ndarray, rows: np.ndarray | None = None):
        """Each 512 windows' ``(pick, score, coarse log speed, fine speed, ood)``: bounded
        memory for any number of windows (windows without context, or a context tracker's
        with theirs: its floor then follows the signal each holds, ``floor_context``).

        Args:
            X: the windows.
            rows: read only these rows of ``X``, in this order (None: every row), 512 at a
                time, so that no copy of the rows is made.
        """
        st, cfg = self.state, self.config
        n = len(X) if rows is None else len(rows)
        for s in range(0, n, 512):
            x = np.asarray(X[s : s + 512] if rows is None else X[rows[s : s + 512]])
            S, feats = spectra(x, self.sample_rate, cfg, st.grid.lo_hz, st.grid.hi_hz)
            pick = np.argmax(feats @ st.surf_coef.T + st.surf_intercept, 1)
            lc = coarse_log_speed(st, feats, cfg)
            scale = None
            if st.floor_context is not None:
                scale = floor_scale(st.floor_context, held_samples(x) / self.sample_rate)
            v, score, ood = match_speed(S, st, cfg, pick, lc, scale)
            yield pick, score, lc, v, ood

    @property
    def scale_se(self) -> float | None:
        """Standard error of the speed scale pinned by the nominal column, log units.

        The shifts give speeds up to one common factor, set by the training sessions' nominal
        column (:func:`~brakedist.models.ordertrack.scale.pin_scale`: the location of the
        column's errors, their shape fitted), its error the bootstrap standard error of that
        location. Every speed this tracker reads carries it; the distances do not (their fit
        was made on the same scale). None for an unfitted tracker or an older file.
        """
        if self.state is None or self.state.scale_se is None:
            return None
        return float(self.state.scale_se[0])

    def macs_per_window(self, length: int = PAPER_LENGTH) -> dict[str, int]:
        """Multiply-adds for one window, counted as the registry counts the CNNs' (products).

        Args:
            length: window length, samples.

        Returns:
            ``correlation`` (the template match over every shift, 3 axes, by FFT as
            ``shift_scores`` does it: 3 forward, 1 inverse, ``n log2 n`` each, and the complex
            products), ``regressions`` (surface and coarse speed), ``fft`` (``n log2 n`` per
            axis for the spectrum, which the CNN counts leave out), ``context`` (with a context:
            the context tracker's total on the longer input) and ``total``; not in the
            total: ``agree_extra``, what a window still weak after the second search (3-9 %
            of a fresh set's windows) costs on top, matched against every other surface's
            template, and ``shift_by_shift``, the correlation summed shift by shift.
        """
        if self.state is None:
            raise InputError("ordertrack: not fitted")
        st = self.state
        n_shift = int(st.shift_range[1] - st.shift_range[0] + 1)
        # nearest neighbours: a distance to every training window; ridge: one product each
        coarse_size = st.coarse_feats.size if self.config.coarse_k > 0 else st.speed_coef.size
        band = int(st.band_bins[1] - st.band_bins[0])
        nfft = max(self.config.n_fft, 1 << int(np.ceil(np.log2(length))))
        nc = next_fast_len(st.grid.n_bins, real=True)
        out = {
            "correlation": int(4 * nc * np.log2(nc) + 3 * 4 * (nc // 2 + 1)),
            "regressions": int(st.surf_coef.size + coarse_size),
            "fft": int(3 * nfft * np.log2(nfft)),
        }
        if self.context is not None:  # a window with context is read by the context's tracker
            out["context"] = self.context.macs_per_window(self.context_samples + length)["total"]
        out["total"] = sum(out.values())
        out["agree_extra"] = out["correlation"] * (len(st.templates) - 1)
        out["shift_by_shift"] = 3 * n_shift * band
        return out

    def fused_distance(self, det: dict[str, np.ndarray], measured_speed_mph: Any) -> np.ndarray:
        """``ordertrack+speed``'s distances: the windows' speeds (``det``, from
        :meth:`predict_details`) blended with a measured speed per window.

        Args:
            det: :meth:`predict_details`'s answer on the windows.
            measured_speed_mph: the measured speed, mph: one for all windows or one each.

        Raises:
            InputError: a tracker fitted without a speed channel, or a speed that is not
                finite and positive.
        """
        if self.speed_fusion is None:
            raise InputError(
                "this ordertrack model was fitted without a speed channel: it takes no "
                "measured speed (fit it on a data set with measured_speed_mph)"
            )
        vm = np.broadcast_to(np.asarray(measured_speed_mph, float), det["speed_mps"].shape)
        if not (np.isfinite(vm) & (vm > 0)).all():
            raise InputError("measured speed must be finite and positive, mph")
        return self.speed_fusion.predict(det["speed_mps"], vm * MPH, det["surface"], det["ood"])[
            "distance_ft"
        ]

    def predict(self, X: np.ndarray, measured_speed_mph: Any = None) -> np.ndarray:
        """Braking distance (ft) of each of (N, 3, L) windows in g.

        Args:
            X: the windows.
            measured_speed_mph: the sessions' measured speed, mph (one, or one per window):
                required by ``ordertrack+speed``, which then blends it in; None for
                ``ordertrack``.

        Raises:
            InputError: ``ordertrack+speed`` without a measured speed.
        """
        det = self.predict_details(X)
        if measured_speed_mph is None:
            if self.name == "ordertrack+speed":
                raise InputError("ordertrack+speed predicts with a measured speed (mph)")
            return det["distance_ft"]
        return self.fused_distance(det, measured_speed_mph)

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
        tracker = cls(meta["sample_rate"], cfg, name=meta["model"])
        tracker.window_length = int(meta["window_length"])
        tracker.surfaces = list(meta["surfaces"])
        tracker.state = state
        if "speed_fusion" in meta:
            tracker.speed_fusion = SpeedFusion.from_dict(meta["speed_fusion"])
        if "context" in meta:
            sub = meta["context"]
            tracker.context = cls(meta["sample_rate"], sub["settings"])
            tracker.context.window_length = int(sub["window_length"])
            tracker.context.surfaces = list(sub["surfaces"])
            tracker.context.state = sub["state"]
        return tracker
