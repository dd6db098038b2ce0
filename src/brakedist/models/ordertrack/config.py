"""The order tracker's settings (``ordertrack``), kept apart from the tracker itself."""

from __future__ import annotations

from dataclasses import dataclass

from brakedist.units import MPH


@dataclass(frozen=True)
class OrderTrackConfig:
    """Settings of the order tracker (which data they were chosen on: docs/ordertrack.md).

    Args:
        band_hz: band whose correlation decides the shift, Hz (at the window's speed).
        du: log-frequency bin, natural-log units (0.001 = 0.1 % of frequency).
        smooth: half-width of the whitening moving mean, log-frequency units.
        n_iter: template/speed alternations.
        nsig: the fine search spans +- this many coarse-speed sigmas.
        v_ref_mps: reference speed of the template coordinates, m/s.
        speed_range: searched speeds as factors of the lowest and highest nominal speed.
        n_fft: FFT size (zero padding samples the peak finely).
        logistic_c: inverse L2 strength of the surface classifier.
        train_search_mph: while fitting, a session's speed is searched within +- this of
            its nominal speed (the protocol's +-2 mph and a margin), so that no training
            session can lock onto a far peak and drag the template with it.
        pool_search: the surfaces' templates are aligned to one speed scale within +- this
            relative shift.
        ood_quantile: a window whose template match is weaker than this quantile of the
            training windows' out-of-session matches, or whose fine speed sits at the edge
            of its search, is flagged ``ood`` and takes the coarse speed: the rolling tones
            are not the ones learned (another tyre), so the fine speed is not trusted. The
            context tracker lowers that floor for a window that holds less signal than the
            windows it was learned on (``floor_context``, :func:`.context.context_floor`).
        fallback_z: a surface falls back to the coarse speed only where the coarse speed's
            out-of-session distance error beats the fine one's by more than this many
            standard errors of their paired per-session difference
            (:mod:`brakedist.models.ordertrack.speedsource`); 0: the plain lower-error rule.
        research_nsig: a window whose match within ``nsig`` sigmas is weaker than the floor
            (or at the edge) is searched again within +- this many sigmas
            (:mod:`brakedist.models.ordertrack.match`); 0: no second search.
        research_accept: the second search's match is taken where it reaches this many
            times the floor.
        shared_lag: the distance fit's ``v`` term (brake lag plus half the rise) is one
            for all surfaces, only ``b = 1 / (2 mu g)`` per surface; False: ``a`` and ``b``
            per surface.
        read_fit: the distance fit (and the common scale's pin) is made on the training
            windows' speeds as the final templates read them
            (:func:`brakedist.models.ordertrack.match.read_back`), not on the
            template/speed alternation's last pinned speeds; False: the latter.
        agree_tol: a window still weak after the second search takes its peak all the
            same where every surface's template puts its peak within this log spread
            (0.005 = 0.5 %) (:func:`brakedist.models.ordertrack.match.match_speed`); 0: off
            (also with one surface or no second search).
        agree_min: ... and each of those matches reaches this many times its surface's
            floor.
        coarse_k: the coarse speed is the distance-weighted mean of this many nearest
            training windows' speeds in band levels (:mod:`brakedist.models.ordertrack.coarse`);
            0: a ridge regression on them.
        vehicle_ood_share: the vehicle check (:mod:`brakedist.models.ordertrack.vehicle_check`):
            where at least this share of a vehicle's windows is ``ood``, the tracker no
            longer fits the vehicle (another tyre) and every window falls back to the
            coarse speed.
        vehicle_min_windows: ... over at least this many windows (fewer: no verdict).
        context_s: seconds of signal before each window's end that the tracker reads (its
            context: in the paper's layout the valid span before the window, in a stream its
            own past; never a sample after the window's end); 0: the window alone, the
            quarter-second tracker. With a context, the low wheel orders (about 2-30, below
            ~200 Hz), which a quarter second cannot resolve (4 Hz bins, about the wheel rate),
            are read by a second tracker of the same kind on the context and the window,
            scored on ``context_band_hz`` (:mod:`brakedist.models.ordertrack.context`).
        context_band_hz: the band that second tracker's match is scored on, Hz (at the
            window's speed): from about order 10 of the wheel (orders 10-20 at 60 Hz over
            15-25 mph) up through the tread comb. Chosen on car 0 (docs/ordertrack.md):
            from 8 Hz the templates learn the engine's orders too, which move with the speed
            only within a gear and with the converter's slip, and pull asphalt sessions a
            few percent off; from 150 Hz the low orders are lost.
        context_min_s: the context tracker is fitted on the training windows that hold at
            least this much context (shorter ones mixed too coarse spectra into its templates).
        context_read_s: a window with at least this much context is read by the context
            tracker; one with less (at a span's start, a lone window) is read as the
            quarter-second tracker reads it, and says so (``short_context``). A file written
            before this setting reads with ``context_min_s`` (its behaviour then).
        band_span_min: where 0.45 fs cuts ``band_hz``'s top so low that the band spans less
            than this ratio of its edges (under 2.5 kHz for 150-3000 Hz), its bottom comes
            down to keep the ratio, but not under ``context_band_hz``'s bottom (the engine's
            orders lie below it): at 1 kHz the band is 60-450 Hz (orders 13-100 of the wheel
            at 20 mph) instead of 150-450 Hz (33-100), at 500 Hz 60-225 Hz (where 150 Hz
            leaves nothing to fit on).
            At 5 kHz and above nothing changes. A fitted tracker records the band it used
            in ``band_hz``. 0 (the default, ``ordertrack``'s): off; ``ordertrack+context``
            sets 7.5 (``context.CONTEXT_BAND_SPAN_MIN``; docs/ordertrack.md).
        precise_levels: spectra and band levels in float64, every window tapered over the
            samples it holds (the context tracker's, whose windows differ in how much context
            they hold); False: float32, as the quarter-second tracker has always read them.
        oos_folds: the out-of-session fine speeds that judge the fallback and the floor come
            from templates learned again without each of this many folds of sessions
            (:func:`brakedist.models.ordertrack.fit._fold_fine`); 0: the session's own share
            taken out of the template learned with it (leave one out: cheap, optimistic on
            few sessions).
    """

    band_hz: tuple[float, float] = (150.0, 3000.0)
    du: float = 0.001
    smooth: float = 0.08
    n_iter: int = 6
    nsig: float = 3.0
    v_ref_mps: float = 20 * MPH
    speed_range: tuple[float, float] = (0.75, 1.2)
    n_fft: int = 1 << 15
    logistic_c: float = 0.1
    train_search_mph: float = 3.0
    pool_search: float = 0.04
    ood_quantile: float = 0.05
    fallback_z: float = 2.0
    research_nsig: float = 6.0
    research_accept: float = 1.2
    shared_lag: bool = True
    read_fit: bool = True
    agree_tol: float = 0.005
    agree_min: float = 0.8
    coarse_k: int = 10
    vehicle_ood_share: float = 0.25
    vehicle_min_windows: int = 100
    context_s: float = 0.0
    context_band_hz: tuple[float, float] = (60.0, 3000.0)
    context_min_s: float = 0.5
    context_read_s: float = 0.5
    band_span_min: float = 0.0
    precise_levels: bool = False
    oos_folds: int = 0
