"""``diagnose``: does a recording carry the wheel-rate comb the order tracker reads?

:func:`diagnose_source` runs the whole analysis on an opened recording: the Welch spectra
(:mod:`~brakedist.diagnose.spectrum`), the harmonic search (:mod:`~brakedist.diagnose.comb`),
the speed a tyre size implies (:mod:`~brakedist.diagnose.tyre`), and whether the recording
has what the tracker needs. :class:`Diagnosis` holds the result; ``to_dict`` is what
``brakedist diagnose --json`` prints.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from brakedist.data.layout import BAND_TOP_FRACTION
from brakedist.diagnose import comb, spectrum
from brakedist.diagnose.source import Source, open_source, select_channels
from brakedist.diagnose.tyre import (
    PASSENGER_CIRCUMFERENCE_M,
    ROLLING_ALLOWANCE,
    Tyre,
    speed_range_mps,
    stated_true_range_mps,
)
from brakedist.errors import InputError
from brakedist.models.ordertrack.config import OrderTrackConfig

#: Road speeds the search spans without a stated speed, m/s (L: 7-252 km/h, from walking
#: pace in a car park to above any passenger car's top speed on most roads).
PLAUSIBLE_SPEED_MPS = (2.0, 70.0)
#: The search needs at least this many harmonics of its fastest rate below 0.45 fs.
MIN_HARMONICS = 8
#: Flat tops: a channel is flagged clipped where more than this share of its samples (and
#: at least ``CLIP_MIN_SAMPLES``) sit at its largest magnitude, or at a PCM file's full scale.
CLIP_SHARE = 1e-4
CLIP_MIN_SAMPLES = 10
_MPS_PER_KMH = 1 / 3.6


@dataclass
class Diagnosis:
    """What ``diagnose`` found. ``to_dict`` gives the JSON; the arrays feed the figures."""

    name: str
    fs: float
    duration_s: float
    channels: list[str]
    searched_hz: tuple[float, float]
    allowed_hz: tuple[float, float] | None
    wheel: comb.Rate | None
    wheel_score: float
    best_hz: float  # the rate the band table is read at (the wheel, else the top score)
    combs: list[comb.Comb]
    bands: list[dict]
    orders: list[dict]
    tread: dict
    tyre: dict | None
    speed: dict
    tracker: dict
    level: dict
    ripple: dict  # whether the pick could be judged against the wheelbase ripple
    # For the figures.
    spectrum_hz: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    spectrum_db: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    f0: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    score: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    harmonic_orders: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    harmonic_z: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    @property
    def comb_present(self) -> bool:
        """Whether a wheel-rate comb was found."""
        return self.wheel is not None

    def to_dict(self) -> dict:
        """The JSON report (SI units in every key's suffix)."""
        w = self.wheel
        return {
            "recording": {
                "file": self.name,
                "sample_rate_hz": self.fs,
                "duration_s": round(self.duration_s, 3),
                "channels": self.channels,
                "usable_bandwidth_hz": round(BAND_TOP_FRACTION * self.fs, 1),
            },
            "search": {
                "wheel_rates_searched_hz": [round(x, 4) for x in self.searched_hz],
                "wheel_rates_allowed_by_stated_speed_hz": None
                if self.allowed_hz is None
                else [round(x, 4) for x in self.allowed_hz],
                "detect_score": comb.Z_DETECT,
                "band_score_shows": comb.Z_BAND,
            },
            "comb_present": self.comb_present,
            "wheel_rate": None
            if w is None
            else {
                "hz": round(w.hz, 5),
                "se_hz": round(w.se_hz, 5),
                "se_pct": round(100 * w.se_hz / w.hz, 3),
                "score": round(self.wheel_score, 2),
                "harmonics_fitted": w.harmonics,
                "method": w.method,
            },
            "bands_at_hz": round(self.best_hz, 5),
            "bands": self.bands,
            "order_bands": self.orders,
            "tread_pitch_comb": self.tread,
            "combs": [
                {"rate_hz": round(c.rate_hz, 4), "score": round(c.score, 2), "harmonic_of": c.of}
                for c in self.combs[:12]
            ],
            "tyre": self.tyre,
            "speed": self.speed,
            "tracker": self.tracker,
            "level": self.level,
            "wheelbase_ripple": self.ripple,
        }


def search_range(
    fs: float, tyre: Tyre | None, speed_mps: float | None, speed_is_true: bool = False
) -> tuple[tuple[float, float], tuple[float, float] | None]:
    """The wheel rates searched and, with a stated speed, the ones it allows, Hz.

    The plausible rates stop where the sample rate leaves fewer than ``MIN_HARMONICS``
    harmonics under 0.45 fs (at 200 Hz: about 80 km/h on a passenger tyre); a stated speed
    is compared with what is found, it does not narrow the search.

    Args:
        fs: sample rate, Hz.
        tyre: the tyre, if known.
        speed_mps: the stated speed, m/s, if any.
        speed_is_true: the stated speed is a true (GPS) one, not a speedometer's.

    Raises:
        InputError: the sample rate leaves no plausible rate (or none the stated speed
            allows) with ``MIN_HARMONICS`` harmonics to be searched.
    """
    circ = tyre.rolling_circumference_m() if tyre else PASSENGER_CIRCUMFERENCE_M
    cap = BAND_TOP_FRACTION * fs / MIN_HARMONICS
    plaus = (PLAUSIBLE_SPEED_MPS[0] / circ[1], min(PLAUSIBLE_SPEED_MPS[1] / circ[0], cap))
    allowed = None
    if speed_mps is not None:
        v = stated_true_range_mps(speed_mps, speed_is_true)
        allowed = (max(v[0], 0.5) / circ[1], v[1] / circ[0])
    low = allowed[0] if allowed else plaus[0]
    if cap <= low:
        need = MIN_HARMONICS * low / BAND_TOP_FRACTION
        what = "the stated speed's slowest" if allowed else "the slowest plausible"
        raise InputError(
            f"sample rate {fs:g} Hz is below what the comb search needs: {MIN_HARMONICS} "
            f"harmonics of {what} wheel rate ({low:.3g} Hz) under 0.45 fs, i.e. at least "
            f"{need:.0f} Hz"
        )
    return plaus, allowed if allowed is None else (allowed[0], min(allowed[1], cap))


def diagnose(
    path: str | Path,
    *,
    channel: str | None = None,
    speed_mps: float | None = None,
    tyre: Tyre | None = None,
    df_floor_hz: float | None = None,
    speed_is_true: bool = False,
) -> Diagnosis:
    """Diagnose a recording file (WAV streamed; session CSV, MDF4, TDMS read whole).

    Args:
        path: the recording.
        channel: one channel (name, axis or 0-based index); None: all, power summed.
        speed_mps: the stated speed, m/s (read as a speedometer's, UN ECE R39, unless
            ``speed_is_true``); compared with the rate found, it never chooses it.
        tyre: the tyre size.
        df_floor_hz: the finest frequency resolution, Hz (None: what the length affords).
        speed_is_true: ``speed_mps`` is a true speed (GPS), not a speedometer's.
    """
    src = open_source(path)
    return diagnose_source(
        src,
        select_channels(src, channel),
        speed_mps=speed_mps,
        tyre=tyre,
        df_floor_hz=df_floor_hz,
        speed_is_true=speed_is_true,
    )


def diagnose_source(
    src: Source,
    cols: list[int],
    *,
    speed_mps: float | None = None,
    tyre: Tyre | None = None,
    df_floor_hz: float | None = None,
    at_hz: float | None = None,
    speed_is_true: bool = False,
) -> Diagnosis:
    """Diagnose an opened recording's channels ``cols``. See :func:`diagnose`.

    ``at_hz`` reads the band and order tables at a known wheel rate (a simulated session's
    truth) instead of the one found; the search and its pick are reported all the same.

    Raises:
        InputError: too short, a sample rate too low for the search, a silent channel.
    """
    plaus, allowed = search_range(src.fs, tyre, speed_mps, speed_is_true)
    sp = spectrum.welch_spectra(src.blocks(cols), src.fs, src.n_frames, src.full_scale, df_floor_hz)
    names = [src.channels[c] for c in cols]
    lev = sp.level
    _check_level(lev, names, src.name)
    bands = comb.whiten(sp)
    lo, hi = _search_span(src, bands, plaus, allowed)
    s = comb.search(bands, lo, hi)
    pick = comb.pick_wheel(s.combs)
    # The rate from the bands as searched (a ripple divided out); the tables below from
    # the bands as measured, so that a band's excess means the same with or without one.
    wheel = comb.refine(s.bands, s, pick.rate_hz) if pick else None
    # No finite score anywhere (one impulse dominating every band: no rate differs from
    # another): no comb, and the tables are read at the lowest rate.
    top = int(np.argmax(np.where(np.isfinite(s.score), s.score, -np.inf)))
    best = wheel.hz if wheel else float(s.f0[top])
    best = best if at_hz is None else float(at_hz)
    Zb, Zo, sc = comb.scores_at(bands, s, np.array([best]))
    k, zk, rk = comb.profile(bands, best)
    band_rows = _band_rows(bands, Zb[:, 0], best, k, rk)
    order_rows = _order_rows(Zo[:, 0], k)
    ripple = _ripple(bands, s.combs, pick, src.n_frames / src.fs)
    tread = _tread(order_rows, k, zk, best, wheel is not None, ripple["may_be_wheelbase_ripple"])
    tyre_d, speed_d = _speeds(tyre, (speed_mps, speed_is_true), wheel)
    tracker = _tracker(src.fs, wheel, tyre, speed_mps, band_rows)
    level = _level(lev, names, src.full_scale)
    tracker["clipped"] = any(c["clipped"] for c in level["channels"])
    agrees = speed_d.get("consistent")
    # A pick that may be the wheelbase ripple is the wheel only where a stated speed agrees.
    tracker["ready"] = (
        _ready(tracker, wheel)
        and agrees is not False
        and (agrees is True or not ripple["may_be_wheelbase_ripple"])
    )
    fz, fdb = _composite(sp, bands)
    return Diagnosis(
        src.name,
        src.fs,
        src.n_frames / src.fs,
        names,
        (float(lo), float(hi)),
        allowed,
        wheel,
        float(sc[0]),
        best,
        s.combs,
        band_rows,
        order_rows,
        tread,
        tyre_d,
        speed_d,
        tracker,
        level,
        ripple,
        fz,
        fdb,
        s.f0,
        s.score,
        k,
        zk,
    )


def _check_level(lev, names: list[str], name: str) -> None:
    """Samples to search, and none of the channels silent (one value throughout)."""
    if lev is None or lev.n == 0:
        raise InputError("the recording holds no samples", name)
    for j, nm in enumerate(names):
        if lev.high[j] == lev.low[j]:
            raise InputError(
                f"channel {nm} is silent: every sample is {lev.high[j]:g}, no spectrum to search",
                name,
            )


def _search_span(src: Source, bands: list, plaus: tuple, allowed: tuple | None):
    """``(lo, hi)``: the wheel rates searched, Hz: the plausible span and the allowed one,
    within what the spectrum resolves and below its top; refused where nothing is left."""
    lo = min(plaus[0], allowed[0]) if allowed else plaus[0]
    hi = max(plaus[1], allowed[1]) if allowed else plaus[1]
    lo = max(lo, comb.MIN_BIN_SPACING * min(b.df for b in bands))
    hi = min(hi, BAND_TOP_FRACTION * src.fs / 2)
    if not lo < hi:
        raise InputError(
            f"no wheel rate can be resolved: {src.n_frames / src.fs:.3g} s at {src.fs:g} Hz "
            "gives too coarse a spectrum",
            src.name,
        )
    return lo, hi


def _ready(tracker: dict, wheel) -> bool:
    """Whether the order tracker can work on this recording: a wheel found, a band, no
    clipping, and a comb that scores."""
    return bool(
        wheel is not None
        and tracker["bandwidth"] != "none"
        and not tracker["clipped"]
        and tracker["comb_score"] is not None
        and tracker["comb_score"] >= comb.Z_BAND
    )


def _ripple(bands, combs: list[comb.Comb], pick: comb.Comb | None, seconds: float) -> dict:
    """Whether the pick could be told from the wheelbase ripple: by the ripple test (step
    4b, where the span resolves it) or by a slower comb at the ripple's ratio under it (step
    4c); where neither, the pick may be the ripple, and how long a span the test needs."""
    if pick is None:
        return {"test_runs": None, "span_needed_s": None, "may_be_wheelbase_ripple": False}
    runs = comb.ripple_test_runs(bands, pick.rate_hz)
    below = any(
        c.of is not None and c.of.startswith(comb.WHEELBASE) and c.rate_hz < pick.rate_hz
        for c in combs
    )
    need = comb.ripple_test_span_s(pick.rate_hz)
    return {
        "test_runs": runs,
        "span_needed_s": round(need, 2) if np.isfinite(need) else None,
        "span_s": round(seconds, 3),
        "ripple_ratio": list(comb.RIPPLE_RATIO),
        "may_be_wheelbase_ripple": bool(not runs and not below),
    }


def _finite(x: float, nd: int = 2) -> float | None:
    return round(float(x), nd) if np.isfinite(x) else None


def _band_rows(bands, zb, rate, k, rk) -> list[dict]:
    rows = []
    f = k * rate
    for b, band in enumerate(bands):
        m = (f >= band.lo) & (f < band.hi)
        rows.append(
            {
                "lo_hz": round(float(band.lo), 2),
                "hi_hz": round(float(band.hi), 2),
                "resolution_hz": round(float(band.df), 4),
                "harmonics": int(m.sum()),
                "score": _finite(zb[b]),
                # Mean level of the harmonics over the band's whitened background, dB.
                "excess_db": _finite(comb._DB * rk[m].mean()) if m.any() else None,
                "level_db": round(band.level_db, 1),
            }
        )
    return rows


def _order_rows(zo, k) -> list[dict]:
    rows = []
    for (a, b), z in zip(comb.ORDER_BANDS, zo, strict=True):
        rows.append(
            {
                "first_order": a,
                "last_order": b if b < 100_000 else None,
                "harmonics": int(((k >= a) & (k <= b)).sum()),
                "score": _finite(z),
            }
        )
    return rows


def _tread(order_rows, k, zk, rate, present, may_be_ripple: bool) -> dict:
    """The tread-pitch comb at ``rate``'s orders: where that rate may be the wheelbase
    ripple, so may they be, and the result says so."""
    a, b = comb.TREAD_ORDERS
    row = next(r for r in order_rows if r["first_order"] == a)
    shows = bool(present and row["score"] is not None and row["score"] >= comb.Z_BAND)
    peak = comb.tread_peak(k, zk) if shows else None
    return {
        "orders": [a, b],
        "score": row["score"],
        "shows": shows,
        "envelope_peak_order": peak,
        "envelope_peak_hz": None if peak is None else round(peak * rate, 1),
        "read_at_a_rate_that_may_be_the_ripple": bool(may_be_ripple),
    }


def _tyre_dict(tyre: Tyre) -> dict:
    rc = tyre.rolling_circumference_m()
    return {
        "code": tyre.code,
        "unloaded_diameter_m": round(tyre.diameter_m, 4),
        "unloaded_circumference_m": round(tyre.circumference_m, 4),
        "rolling_circumference_m": [round(rc[0], 4), round(rc[1], 4)],
        "rolling_allowance": f"{100 * (1 - ROLLING_ALLOWANCE[1]):g}-"
        f"{100 * (1 - ROLLING_ALLOWANCE[0]):g} % under the unloaded circumference",
    }


def _speeds(tyre, stated: tuple[float | None, bool], wheel) -> tuple[dict | None, dict]:
    """The tyre's report and the speed's: implied by the rate found, stated, and whether the
    two agree (the stated speed's true range against the one the rate and tyre imply, or
    without a tyre the rates it allows on any passenger tyre; None: no comb to compare)."""
    speed_mps, is_true = stated
    speed: dict = {"tyre": "unknown" if tyre is None else tyre.code}
    circ = tyre.rolling_circumference_m() if tyre else PASSENGER_CIRCUMFERENCE_M
    if wheel is not None and tyre is not None:
        v = speed_range_mps(wheel.hz, circ)
        speed["implied_mps"] = [round(v[0], 3), round(v[1], 3)]
        speed["implied_kmh"] = [round(v[0] * 3.6, 2), round(v[1] * 3.6, 2)]
    if speed_mps is not None:
        t = stated_true_range_mps(speed_mps, is_true)
        speed["stated_kmh"] = round(speed_mps * 3.6, 2)
        speed["stated_by"] = "GPS (a true speed)" if is_true else "speedometer (UN ECE R39)"
        speed["true_kmh_allowed"] = [round(t[0] * 3.6, 2), round(t[1] * 3.6, 2)]
        if not is_true:
            speed["true_kmh_allowed_by_r39"] = speed["true_kmh_allowed"]
        speed["consistent"] = None
        if wheel is not None:
            v = speed_range_mps(wheel.hz, circ)
            speed["consistent"] = bool(v[0] <= t[1] and v[1] >= t[0])
        if wheel is not None and tyre is not None:
            # The rate found over the wheel rate the stated speed implies on this tyre (a
            # wheelbase ripple's lies at comb.RIPPLE_RATIO).
            speed["rate_over_stated_wheel_rate"] = [
                round(wheel.hz * circ[0] / t[1], 3),
                round(wheel.hz * circ[1] / max(t[0], 0.5), 3),
            ]
    return (None if tyre is None else _tyre_dict(tyre)), speed


def _tracker(fs, wheel, tyre, speed_mps, band_rows) -> dict:
    cfg = OrderTrackConfig()
    # The tracker's band is in Hz at its reference speed and moves with the speed.
    if wheel is None:
        return {
            "band_hz": None,
            "bandwidth": "unknown",
            "comb_score": None,
            "speed_from": None,
            "covered": None,
        }
    if tyre is not None:
        v = wheel.hz * float(np.mean(tyre.rolling_circumference_m()))
        frm = "the tyre size"
    elif speed_mps is not None:
        v, frm = speed_mps, "the stated speed"
    else:  # a comb without a tyre or a speed says no speed: the band is not placed
        return {
            "band_hz": None,
            "bandwidth": "unknown (give --tyre or a speed)",
            "comb_score": None,
            "speed_from": None,
            "covered": None,
        }
    a, b = (f * v / cfg.v_ref_mps for f in cfg.band_hz)
    top = BAND_TOP_FRACTION * fs
    covered = float(np.clip(np.log(min(b, top) / a) / np.log(b / a), 0, 1)) if top > a else 0.0
    bandwidth = "full" if covered >= 0.999 else ("partial" if covered > 0 else "none")
    # The octave bands whose (geometric) centre lies inside the tracker's band.
    zs = [
        r["score"]
        for r in band_rows
        if r["score"] is not None and a <= np.sqrt(r["lo_hz"] * r["hi_hz"]) <= b
    ]
    score = float(np.sum(zs) / np.sqrt(len(zs))) if zs else None
    return {
        "band_hz": [round(a, 1), round(b, 1)],
        "speed_from": frm,
        "speed_mps": round(v, 3),
        "covered": round(covered, 3),
        "bandwidth": bandwidth,
        "comb_score": None if score is None else round(score, 2),
    }


def _level(lev, names, full_scale) -> dict:
    chans = []
    for j, nm in enumerate(names):
        n_at = int(lev.at_full_scale[j]) if full_scale is not None else int(lev.at_peak[j])
        clipped = n_at >= max(CLIP_MIN_SAMPLES, CLIP_SHARE * lev.n)
        chans.append(
            {
                "channel": nm,
                "peak": float(lev.peak[j]),
                "rms": float(np.sqrt(lev.sumsq[j] / lev.n)),
                "samples_at_limit": n_at,
                "limit": "full scale" if full_scale is not None else "the channel's own peak",
                "clipped": bool(clipped),
            }
        )
    return {"channels": chans}


def _composite(sp: spectrum.Spectra, bands) -> tuple[np.ndarray, np.ndarray]:
    """Each band's spectrum at its own resolution, joined: the figure's curve (dB)."""
    fs_, ps = [], []
    for b, band in enumerate(bands):
        p = sp.psd[sp.band_nperseg[b]]
        i0, i1 = int(np.ceil(band.lo / band.df)), min(int(band.hi / band.df), p.size - 1)
        fs_.append(np.arange(i0, i1 + 1) * band.df)
        ps.append(p[i0 : i1 + 1])
    f, p = np.concatenate(fs_), np.concatenate(ps)
    return f, comb._DB * np.log(np.maximum(p, np.finfo(float).tiny))
