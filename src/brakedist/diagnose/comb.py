"""The training-free harmonic search for the wheel-rate comb.

Everything that turns with the wheel puts power at whole multiples k f_w of the wheel rate
f_w: the tyre's non-uniformity at low orders, the tread-pitch comb near the pitch count
(about 60-75). The search asks, for every candidate rate f0, whether the whitened spectrum
is high at k f0 for the k in each octave band, and compares the answer with the same
question asked at every other (wrong) rate:

1. **Whiten.** Per resolution, the log power minus its running median over +-8 Hz (at least
   8 bins): the slow shape of the spectrum (resonances, the microphone's or mount's
   response) goes; lines stay. Per band, standardised to mean 0 and standard deviation 1,
   and clipped to +-``Z_CLIP``, so that one strong line (an engine order, a cavity mode)
   adds at most ``Z_CLIP`` to any comb: a comb needs many harmonics.
2. **Band score.** ``S_b(f0) = sum_k z(k f0) / sqrt(n)`` over the n harmonics in band b, the
   matched-filter statistic of a comb of equal lines (for the true rate it grows as
   sqrt(n); at f0/2 or 2 f0 only half the harmonics hit, and it is sqrt(2) lower).
3. **Against wrong rates.** Each band's score is standardised by its median and spread
   (1.4826 MAD) over all candidate rates, most of which are wrong: 0 means no comb at that
   rate, as at any other. The overall score is the bands' Stouffer sum, standardised the
   same way.
4. **Which comb is the wheel.** Every local maximum over ``Z_DETECT`` is a comb; a comb at a
   small ratio p/q (p, q <= 5) of a stronger one is that one's sub- or super-harmonic. Of
   the independent combs the wheel is the slowest: everything else that turns with the speed
   turns faster (the propshaft at the final-drive ratio, the engine at the overall ratio,
   above 2 in every gear of a passenger car), and the slow road combs (concrete joints every
   4-5 m) are weak. One slower comb can be strong: the front and the rear axle meet the
   same road one wheelbase / v apart, and their sum ripples with period v / wheelbase;
   on the simulated car (2.85 m) it reaches the detection score only where the driver's
   speed wander (0.2 % rms) is switched off, which smears the ripple's high orders. A
   stated speed does not choose the comb: the pick is made without it and compared with it.
4b. **A comb is lines.** A score peak is a comb only where its own harmonics show as lines
   (a local maximum within one bin of k f0, whitened z >= ``Z_BAND`` or ``LINE_EXCESS_DB``
   over the local background): at least ``MIN_LINES`` of them within ``LINE_SPAN_DB`` of the
   strongest one's excess. One line (a pure tone) and its aliases at f / k fail: every
   other harmonic there is leakage or a quantisation product, tens of dB under the tone.
   Where the strong lines' orders share a factor g > 1, the peak is a slower copy of a comb at
   g f0 (f0 / 2 sees only the even harmonics of f0). Where most of its strong lines are lines
   of a stronger comb (within a bin, counted only in bands that resolve that comb's lines
   ``ALIAS_BINS`` bins apart, so chance coincidences stay rare), it aliases that comb (a rate
   a few % off a dense comb meets one of its lines every few orders). A ripple is not a
   comb of lines either: where the linear whitened power over the harmonic phase (k f0 to
   (k+1) f0, pooled over the bands that resolve it) dips as far under its mean as it peaks
   over it (a cosine: the front and rear axles' sum, v / wheelbase), the peak is a ripple.
4c. **A ripple by its rate.** On a short span (the protocol's 1.5-5 s) the Welch bins are too
   coarse for step 4b's test at a 2-4 Hz ripple. There the slowest independent comb is taken
   for the wheelbase ripple where a faster independent comb lies 1 / ``RIPPLE_RATIO`` above
   it: a tyre's circumference is shorter than a passenger car's wheelbase, so its ripple is
   always the slower (``benchmarks/diagnose_sessions.py``; a long recording is judged by 4b).
   Where neither can judge the pick (too short a span for 4b, no faster comb at the ratio),
   the pick may be the ripple: ``diagnose`` says so and does not call the tracker ready on
   it unless a stated speed agrees (:func:`ripple_test_span_s`: the span 4b would need).
5. **Rate and uncertainty.** The harmonics detected at the picked rate (z >= 3 in a band
   whose comb shows) are located to a fraction of a bin (a parabola through the log power);
   the rate is their least-squares slope ``f_k = k f_w`` (weights 1/df^2) and its standard
   error comes from their residuals, which hold the speed's own wander. With fewer than
   three such harmonics, the half-width of the score's peak.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import gcd

import numpy as np
from scipy.ndimage import maximum_filter1d, median_filter

from brakedist.diagnose.spectrum import DF_MIN_HZ, MIN_SEGMENTS, Spectra

#: Per-bin whitened values are clipped to +- this (step 1).
Z_CLIP = 3.0
#: An overall score at least this high is a comb: on white noise the largest of some 10^4
#: effectively independent wrong rates is about 4 (a Gaussian's 1e-4 tail is 3.7).
Z_DETECT = 5.0
#: A band (or an order band) whose score reaches this shows the comb; a single harmonic
#: counts as detected at this whitened level, too.
Z_BAND = 3.0
#: Harmonics closer than this many bins are not resolved: a band scores only rates above it.
MIN_BIN_SPACING = 3
#: A band narrower than this many bins is not scored: its wrong rates would all read the
#: same few bins, and their spread says nothing.
MIN_BAND_BINS = 12
#: Candidate rates are spaced by this in log frequency: at order 333 (the highest any band
#: resolves, spectrum.RTOL) a step moves the harmonic by 0.25 of a 0.1 % bin.
GRID_STEP = 2.5e-4
#: Whitening window: +- this many Hz, and at least ``WHITEN_BINS`` bins.
WHITEN_HZ = 8.0
WHITEN_BINS = 8
#: A comb is another's sub- or super-harmonic where their ratio is within this of p/q, for
#: p, q <= ``MAX_PQ`` or a whole multiple or fraction up to ``MAX_MULTIPLE``.
RATIO_TOL = 0.004
MAX_MULTIPLE = 8
#: Two score peaks closer than this are one comb whose rate moved during the recording (a
#: driver holds a speed to about 0.5 %); the weaker is dropped.
SAME_TOL = 0.01
MAX_PQ = 5
#: A comb needs at least this many lines within ``LINE_SPAN_DB`` of its strongest (step 4b).
MIN_LINES = 3
LINE_SPAN_DB = 30.0
#: A harmonic whose bin stands this far over its whitened background is a line even where
#: the band's spread (a noise-free signal's leakage spans 100 dB) keeps its z under Z_BAND.
LINE_EXCESS_DB = 20.0
#: A comb aliases a stronger one where at least this share of its strong lines are the
#: stronger one's, counted in bands that hold the stronger one's lines this many bins apart.
ALIAS_SHARE = 0.6
ALIAS_BINS = 10
#: Harmonic phase bins of the ripple test, the bins per period a band needs to take part,
#: and the trough-to-peak balance above which the peak is a ripple (a cosine: 1; lines on a
#: background: about the line's share of the period).
RIPPLE_PHASES = 12
RIPPLE_BINS = 6
RIPPLE_BALANCE = 0.5
RIPPLE = "a ripple, not lines"
#: A wheelbase ripple's rate over the wheel's is the tyre's rolling circumference over the
#: wheelbase, C / L. Passenger cars (an assumption, from 13-20 inch wheels and 2.3-3.5 m
#: wheelbases): C 1.7-2.5 m, L 2.3-3.5 m, so 0.5-0.98 (the Volvo 340: 1.81 / 2.40 = 0.75; the
#: simulated car: 2.03 / 2.85 = 0.71). Where a span is too short for the ripple test (no band
#: holds ``RIPPLE_BINS`` bins in its period), a comb at this ratio under a faster independent
#: one is taken for the ripple (step 4c).
RIPPLE_RATIO = (0.5, 0.98)
WHEELBASE = "the wheelbase ripple by its rate"
#: Order bands of the wheel: the first order (non-uniformity, imbalance), the next low ones,
#: the mid orders, the tread-pitch region (60-75 pitches spread by 0.8-1.2 sequencing, with
#: margin), and above.
ORDER_BANDS = ((1, 1), (2, 4), (5, 29), (30, 150), (151, 100_000))
TREAD_ORDERS = (30, 150)
#: Half-width of the moving mean over orders that finds the tread comb's envelope peak.
TREAD_SMOOTH = 5
_DB = 10.0 / np.log(10.0)
_CHUNK_PAIRS = 1 << 22
#: A line this far under the spectrum's strongest bin is under what any recording resolves (a
#: 24-bit converter's range is 146 dB at best, about 120 in practice; float32's rounding sits
#: near -150 dB): rounding products of a tone, not lines of a comb (a float32 1 kHz tone at
#: 8 kHz repeats its rounding every 8 samples, which makes lines at every 1 kHz harmonic).
DYNAMIC_RANGE_DB = 120.0


@dataclass
class _Band:
    lo: float
    hi: float
    df: float
    z: np.ndarray  # standardised whitened log power at this band's resolution (all bins)
    zc: np.ndarray  # ... clipped to +-Z_CLIP
    r: np.ndarray  # whitened log power (natural-log units), band mean removed
    logp: np.ndarray  # log power (for the sub-bin peak)
    level_db: float  # mean PSD over the band, dB re 1 unit^2/Hz
    floor_logp: float = -np.inf  # lines under this log power are not resolved (DYNAMIC_RANGE_DB)


def whiten(sp: Spectra) -> list[_Band]:
    """Step 1 for every band (see the module docstring).

    Args:
        sp: the recording's spectra.
    """
    cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    out = []
    for b, k in enumerate(sp.band_nperseg):
        df = sp.df(k)
        if k not in cache:
            p = sp.psd[k]
            tiny = max(float(p[p > 0].min()) if (p > 0).any() else 1e-300, 1e-300)
            logp = np.log(np.maximum(p, tiny))
            w = max(WHITEN_BINS, int(np.ceil(WHITEN_HZ / df)))
            cache[k] = (logp, logp - median_filter(logp, size=2 * w + 1, mode="nearest"))
        logp, r = cache[k]
        lo, hi = sp.edges[b], sp.edges[b + 1]
        i0, i1 = int(np.ceil(lo / df)), min(int(np.floor(hi / df)), r.size - 1)
        seg = r[i0 : i1 + 1]
        mu, sd = float(seg.mean()), float(seg.std()) or 1.0
        z = (r - mu) / sd
        level = float(_DB * np.log(np.mean(np.exp(logp[i0 : i1 + 1]))))
        out.append(_Band(lo, hi, df, z, np.clip(z, -Z_CLIP, Z_CLIP), r - mu, logp, level))
    top = max((float(logp.max()) for logp, _ in cache.values()), default=-np.inf)
    for band in out:
        band.floor_logp = top - DYNAMIC_RANGE_DB / _DB
    return out


def _harmonics(band: _Band, f0: np.ndarray, offset: float = 0.0):
    """Flattened (candidate index, order k) pairs of every harmonic (k + offset) f0 in the
    band."""
    ok = (f0 >= MIN_BIN_SPACING * band.df) & ((band.hi - band.lo) >= MIN_BAND_BINS * band.df)
    kmin = np.maximum(np.ceil(band.lo / f0 - offset), 1)
    kmax = np.floor(np.nextafter(band.hi, 0) / f0 - offset)
    cnt = np.where(ok, np.maximum(kmax - kmin + 1, 0), 0).astype(np.int64)
    g = np.repeat(np.arange(f0.size), cnt)
    start = np.cumsum(cnt) - cnt
    k = np.arange(g.size) - np.repeat(start, cnt) + np.repeat(kmin.astype(np.int64), cnt)
    return g, k, cnt


def raw_scores(
    bands: list[_Band], f0: np.ndarray, offset: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Step 2: the band scores and the order-band scores of every candidate rate.

    Args:
        bands: the whitened bands.
        f0: candidate rates, Hz.
        offset: score (k + offset) f0 instead of k f0 (0.5: the midpoints between them).

    Returns:
        ``(S, O)``: (bands, rates) and (order bands, rates) scores, NaN where a band holds
        no resolved harmonic of the rate.
    """
    nob = len(ORDER_BANDS)
    starts = np.array([a for a, _ in ORDER_BANDS])
    S = np.full((len(bands), f0.size), np.nan)
    osum = np.zeros((nob, f0.size))
    ocnt = np.zeros((nob, f0.size))
    # Chunks of candidates, so the flattened pairs stay a few million at a time.
    per = max(1, int(_CHUNK_PAIRS / max(1.0, bands[-1].hi / f0.min())))
    for a in range(0, f0.size, per):
        fc = f0[a : a + per]
        for b, band in enumerate(bands):
            g, k, cnt = _harmonics(band, fc, offset)
            if g.size == 0:
                continue
            idx = np.rint((k + offset) * fc[g] / band.df).astype(np.int64)
            idx = np.minimum(idx, band.zc.size - 1)
            v = band.zc[idx]
            s = np.bincount(g, v, fc.size)
            with np.errstate(invalid="ignore", divide="ignore"):
                S[b, a : a + fc.size] = np.where(cnt > 0, s / np.sqrt(cnt), np.nan)
            ob = np.searchsorted(starts, k, side="right") - 1
            flat = ob * fc.size + g
            osum[:, a : a + fc.size] += np.bincount(flat, v, nob * fc.size).reshape(nob, -1)
            ocnt[:, a : a + fc.size] += np.bincount(flat, None, nob * fc.size).reshape(nob, -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ords = np.where(ocnt > 0, osum / np.sqrt(ocnt), np.nan)
    return S, ords


@dataclass
class Null:
    """Median and spread over the wrong rates of each score row (step 3)."""

    med: np.ndarray
    spread: np.ndarray

    @classmethod
    def of(cls, X: np.ndarray) -> Null:
        """The null of each row of X (a row with no finite value gets NaN, never a warning)."""
        med = np.full(X.shape[0], np.nan)
        mad = np.full(X.shape[0], np.nan)
        live = np.isfinite(X).any(axis=1)
        if live.any():
            med[live] = np.nanmedian(X[live], axis=1)
            mad[live] = np.nanmedian(np.abs(X[live] - med[live, None]), axis=1)
        spread = 1.4826 * np.where(np.isfinite(mad) & (mad > 0), mad, np.nan)
        return cls(np.nan_to_num(med), spread)

    def z(self, X: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            return (X - self.med[:, None]) / self.spread[:, None]


def stouffer(Z: np.ndarray) -> np.ndarray:
    """The bands' standardised scores combined: sum / sqrt(count), NaN bands left out."""
    m = np.isfinite(Z)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(m.any(0), np.where(m, Z, 0).sum(0) / np.sqrt(m.sum(0)), np.nan)


@dataclass
class Comb:
    """A comb found: its rate, its overall score, and the stronger comb it derives from."""

    rate_hz: float
    score: float
    of: str | None = None  # "p/q x F Hz" where it is a sub- or super-harmonic
    lo_hz: float = 0.0  # the weaker peaks within SAME_TOL it absorbed span lo_hz-hi_hz
    hi_hz: float = 0.0


@dataclass
class Search:
    """The search over the candidate rates (everything figures and reports need)."""

    f0: np.ndarray
    score: np.ndarray  # overall, standardised against the wrong rates
    band_z: np.ndarray  # (bands, rates)
    order_z: np.ndarray  # (order bands, rates)
    band_null: Null
    order_null: Null
    overall_null: Null
    combs: list[Comb] = field(default_factory=list)
    bands: list[_Band] = field(default_factory=list)  # as searched (a ripple divided out)


def _search(bands: list[_Band], f_lo: float, f_hi: float) -> Search:
    """Steps 2-4 over log-spaced candidate rates from ``f_lo`` to ``f_hi``, one pass.

    Args:
        bands: the whitened bands.
        f_lo: lowest candidate rate, Hz.
        f_hi: highest candidate rate, Hz.
    """
    f0 = np.exp(np.arange(np.log(f_lo), np.log(f_hi), GRID_STEP))
    S, ords = raw_scores(bands, f0)
    bn, on = Null.of(S), Null.of(ords)
    Zb, Zo = bn.z(S), on.z(ords)
    st = stouffer(Zb)[None, :]
    an = Null.of(st)
    score = an.z(st)[0]
    out = Search(f0, score, Zb, Zo, bn, on, an, bands=bands)
    out.combs = _combs(bands, f0, score)
    return out


def search(bands: list[_Band], f_lo: float, f_hi: float) -> Search:
    """Steps 2-4 over log-spaced candidate rates from ``f_lo`` to ``f_hi``; where the
    strongest independent-looking peak is a ripple, once more on the bands with that ripple
    divided out (its broad peaks lift every rate near one of them, and so hide a weaker
    comb of lines), the ripple kept in the list.

    Args:
        bands: the whitened bands.
        f_lo: lowest candidate rate, Hz.
        f_hi: highest candidate rate, Hz.
    """
    first = _search(bands, f_lo, f_hi)
    ripples = [c for c in first.combs if c.of is not None and c.of.startswith(RIPPLE)]
    if not ripples:
        return _by_rate(first)
    again = _search(deflate(bands, ripples[0].rate_hz), f_lo, f_hi)
    keep = [c for c in again.combs if abs(c.rate_hz / ripples[0].rate_hz - 1) >= SAME_TOL]
    again.combs = sorted([ripples[0], *keep], key=lambda c: -c.score)
    return _by_rate(again)


def _by_rate(s: Search) -> Search:
    """Step 4c: on a span too short for the ripple test, the slowest independent comb is the
    wheelbase ripple where a faster independent comb lies at ``RIPPLE_RATIO`` above it (then
    that one, or a faster one still, is the wheel); marked so, until none is left."""
    lo, hi = RIPPLE_RATIO
    while True:
        ind = sorted((c for c in s.combs if c.of is None), key=lambda c: c.rate_hz)
        if len(ind) < 2 or ripple_test_runs(s.bands, ind[0].rate_hz):
            return s
        slow = ind[0]
        faster = [c for c in ind[1:] if lo <= slow.rate_hz / c.rate_hz < hi]
        if not faster:
            return s
        slow.of = (
            f"{WHEELBASE} ({slow.rate_hz / faster[0].rate_hz:.2f} x {faster[0].rate_hz:.4g} Hz)"
        )


def ripple_test_runs(bands: list[_Band], rate_hz: float) -> bool:
    """Whether step 4b's ripple test can judge a comb at ``rate_hz``: some band holds
    ``RIPPLE_BINS`` bins in one period of it.

    Args:
        bands: the whitened bands.
        rate_hz: the comb's rate, Hz.
    """
    return any(_resolves(b, rate_hz, RIPPLE_BINS) for b in bands)


def ripple_test_span_s(rate_hz: float) -> float:
    """The shortest recording on which step 4b's ripple test can judge a comb at
    ``rate_hz``, s: its finest bins (``spectrum.resolution_floor_hz``) ``RIPPLE_BINS`` to
    a period; inf where even the finest resolution (``spectrum.DF_MIN_HZ``) is too coarse.

    Args:
        rate_hz: the comb's rate, Hz.
    """
    if rate_hz < RIPPLE_BINS * DF_MIN_HZ:
        return float("inf")
    return (MIN_SEGMENTS + 1) / 2 * RIPPLE_BINS / rate_hz


def deflate(bands: list[_Band], rate_hz: float) -> list[_Band]:
    """The bands with a ripple of period ``rate_hz`` removed: in each band that resolves
    its phase, the mean whitened log power per harmonic phase subtracted, then standardised
    again.

    Args:
        bands: the whitened bands.
        rate_hz: the ripple's rate, Hz.
    """
    out = []
    n = RIPPLE_PHASES
    for band in bands:
        if not _resolves(band, rate_hz, RIPPLE_BINS):
            out.append(band)
            continue
        i0, i1 = int(np.ceil(band.lo / band.df)), min(int(band.hi / band.df), band.r.size - 1)
        ph = ((np.arange(i0, i1 + 1) * band.df / rate_hz + 0.5 / n) % 1 * n).astype(int) % n
        seg = band.r[i0 : i1 + 1]
        prof = np.bincount(ph, seg, n) / np.maximum(np.bincount(ph, None, n), 1)
        r = band.r.copy()
        r[i0 : i1 + 1] = seg - prof[ph]
        mu, sd = float(r[i0 : i1 + 1].mean()), float(r[i0 : i1 + 1].std()) or 1.0
        z = (r - mu) / sd
        out.append(_Band(band.lo, band.hi, band.df, z, np.clip(z, -Z_CLIP, Z_CLIP), r - mu,
                         band.logp, band.level_db, band.floor_logp))  # fmt: skip
    return out


def _combs(bands: list[_Band], f0: np.ndarray, score: np.ndarray) -> list[Comb]:
    """Local maxima over ``Z_DETECT`` that are combs of lines (step 4b), each marked where a
    stronger one explains it."""
    s = np.nan_to_num(score, nan=-np.inf)
    w = int(round(0.002 / GRID_STEP))
    peak = (s == maximum_filter1d(s, 2 * w + 1, mode="nearest")) & (s >= Z_DETECT)
    order = np.argsort(-s[peak])
    found: list[Comb] = []
    for i in np.flatnonzero(peak)[order]:
        c = Comb(float(f0[i]), float(s[i]), None, float(f0[i]), float(f0[i]))
        same = [f for f in found if abs(c.rate_hz / f.rate_hz - 1) < SAME_TOL]
        if same:
            same[0].lo_hz = min(same[0].lo_hz, c.rate_hz)
            same[0].hi_hz = max(same[0].hi_hz, c.rate_hz)
            continue
        strong = strong_lines(lines_at(bands, c.rate_hz))
        if len(strong) < MIN_LINES:
            continue  # one line and its aliases, or noise: no comb
        for other in found:
            pq = ratio_of(c.rate_hz, other.lo_hz, other.hi_hz)
            if pq is not None:
                c.of = f"{pq[0]}/{pq[1]} x {other.rate_hz:.4g} Hz"
                break
        c.of = c.of or _explained(bands, c.rate_hz, strong, found)
        found.append(c)
    return found


@dataclass
class Line:
    """One harmonic that shows as a line: its order, band, bin, sub-bin offset and excess."""

    k: int
    band: int
    j: int
    d: float  # sub-bin offset of the parabola's peak, bins
    excess_db: float  # over the band's whitened background


def line_at(
    band: _Band, k: int, rate_hz: float, by_excess: bool = True
) -> tuple[int, float] | None:
    """The bin within one of k x ``rate_hz`` that shows a line there, and its sub-bin offset.

    Args:
        band: the whitened band.
        k: the harmonic order.
        rate_hz: the rate, Hz.
        by_excess: a bin ``LINE_EXCESS_DB`` over its background is a line too (False: only
            z >= ``Z_BAND``, what the rate's fit uses: lines that stand out of their band).
    """
    c = int(round(k * rate_hz / band.df))
    if c < 2 or c + 2 >= band.z.size:
        return None
    j = c - 1 + int(np.argmax(band.z[c - 1 : c + 2]))
    if not (band.z[j] >= Z_BAND or (by_excess and _DB * band.r[j] >= LINE_EXCESS_DB)):
        return None
    if band.logp[j] < band.floor_logp:
        return None  # under the recording's dynamic range: rounding, not a line
    if by_excess and not (band.logp[j] >= band.logp[j - 1] and band.logp[j] >= band.logp[j + 1]):
        return None  # a tone's skirt, not a line of its own: a line is a local maximum
    y0, y1, y2 = band.logp[j - 1 : j + 2]
    den = y0 - 2 * y1 + y2
    d = 0.5 * (y0 - y2) / den if den < 0 else 0.0
    return j, float(np.clip(d, -0.5, 0.5))


def _resolves(band: _Band, rate_hz: float, bins: float = MIN_BIN_SPACING) -> bool:
    return rate_hz >= bins * band.df and band.hi - band.lo >= MIN_BAND_BINS * band.df


def lines_at(bands: list[_Band], rate_hz: float) -> list[Line]:
    """Every harmonic of ``rate_hz`` that shows as a line, in every band that resolves it.

    Args:
        bands: the whitened bands.
        rate_hz: the rate, Hz.
    """
    out = []
    for b, band in enumerate(bands):
        if not _resolves(band, rate_hz):
            continue
        for k in range(int(np.ceil(band.lo / rate_hz)), int(np.floor(band.hi / rate_hz)) + 1):
            hit = line_at(band, k, rate_hz)
            if hit is not None:
                out.append(Line(k, b, hit[0], hit[1], float(_DB * band.r[hit[0]])))
    return out


def strong_lines(lines: list[Line]) -> list[Line]:
    """The lines within ``LINE_SPAN_DB`` of the strongest one's excess.

    Args:
        lines: the lines of one rate.
    """
    if not lines:
        return []
    top = max(ln.excess_db for ln in lines)
    return [ln for ln in lines if ln.excess_db >= top - LINE_SPAN_DB]


def _explained(bands: list[_Band], rate_hz: float, strong: list[Line], found: list[Comb]):
    """Step 4b's reasons a comb of lines is not independent (or None): a slower copy, an
    alias of a stronger comb, a ripple."""
    g = 0
    for ln in strong:
        g = gcd(g, ln.k)
    if g > 1:
        return f"1/{g} x {g * rate_hz:.4g} Hz (its strong lines are multiples of order {g})"
    for other in (f for f in found if f.of is None):
        counted = [ln for ln in strong if _resolves(bands[ln.band], other.rate_hz, ALIAS_BINS)]
        shared = [ln for ln in counted if _on_comb(bands[ln.band], ln.j, other.rate_hz)]
        if len(counted) >= MIN_LINES and len(shared) >= ALIAS_SHARE * len(counted):
            return f"aliases {other.rate_hz:.4g} Hz (its lines are that comb's)"
    if ripple_balance(bands, rate_hz) >= RIPPLE_BALANCE:
        return RIPPLE + " (dips as deep as its peaks: an axle-to-axle delay)"
    return None


def _on_comb(band: _Band, j: int, rate_hz: float) -> bool:
    """Whether bin j lies within one bin of a harmonic of ``rate_hz``."""
    m = max(1, int(round(j * band.df / rate_hz)))
    return abs(j - m * rate_hz / band.df) <= 1.0


def ripple_balance(bands: list[_Band], rate_hz: float) -> float:
    """How far the linear whitened power dips under its mean against how far it peaks over
    it, over the harmonic phase of ``rate_hz`` (1: a cosine ripple; lines on a background:
    about their share of the period; 0 where no band resolves the phase).

    Args:
        bands: the whitened bands.
        rate_hz: the rate, Hz.
    """
    n = RIPPLE_PHASES
    acc, cnt = np.zeros(n), np.zeros(n)
    for band in bands:
        if not _resolves(band, rate_hz, RIPPLE_BINS):
            continue
        i0, i1 = int(np.ceil(band.lo / band.df)), min(int(band.hi / band.df), band.r.size - 1)
        ph = ((np.arange(i0, i1 + 1) * band.df / rate_hz + 0.5 / n) % 1 * n).astype(int) % n
        acc += np.bincount(ph, np.exp(np.minimum(band.r[i0 : i1 + 1], 50.0)), n)
        cnt += np.bincount(ph, None, n)
    if not (cnt > 0).all():
        return 0.0
    prof = acc / cnt
    mean = prof.mean()
    return float((mean - prof.min()) / (prof.max() - mean)) if prof.max() > mean else 0.0


def ratio_of(f: float, lo: float, hi: float) -> tuple[int, int] | None:
    """The small ratio p/q (see ``RATIO_TOL``; not 1) that puts f within ``RATIO_TOL`` of
    p/q times a comb whose rate spans ``lo``-``hi``, if any.

    Args:
        f: a rate, Hz.
        lo: the other comb's lowest rate, Hz.
        hi: its highest, Hz.
    """
    pairs = {(p, q) for p in range(1, MAX_PQ + 1) for q in range(1, MAX_PQ + 1)}
    pairs |= {(n, 1) for n in range(2, MAX_MULTIPLE + 1)}
    pairs |= {(1, n) for n in range(2, MAX_MULTIPLE + 1)}
    for p, q in sorted(pairs, key=lambda pq: (pq[1], pq[0])):
        if p == q or gcd(p, q) != 1:
            continue
        g = f * q / p
        if lo * (1 - RATIO_TOL) < g < hi * (1 + RATIO_TOL):
            return p, q
    return None


def pick_wheel(combs: list[Comb]) -> Comb | None:
    """Step 4's rule: the slowest independent comb (a stated speed does not choose it).

    Args:
        combs: the combs found.
    """
    independent = [c for c in combs if c.of is None]
    return min(independent, key=lambda c: c.rate_hz) if independent else None


def scores_at(bands: list[_Band], s: Search, f: np.ndarray):
    """Standardised band, order-band and overall scores at rates ``f`` (the same nulls).

    Args:
        bands: the whitened bands.
        s: the search (its nulls).
        f: rates, Hz.
    """
    S, ords = raw_scores(bands, np.atleast_1d(np.asarray(f, float)))
    Zb, Zo = s.band_null.z(S), s.order_null.z(ords)
    return Zb, Zo, s.overall_null.z(stouffer(Zb)[None, :])[0]


@dataclass
class Rate:
    """The wheel rate, its standard error and how they were found."""

    hz: float
    se_hz: float
    harmonics: int  # detected harmonics the fit used (0: the score peak's width)
    method: str


def refine(bands: list[_Band], s: Search, coarse_hz: float) -> Rate:
    """Step 5 (see the module docstring).

    Args:
        bands: the whitened bands.
        s: the search.
        coarse_hz: the picked comb's rate on the candidate grid, Hz.
    """
    f = coarse_hz * np.exp(np.linspace(-0.004, 0.004, 401))
    Zb, _, score = scores_at(bands, s, f)
    i = int(np.nanargmax(score))
    fine = float(f[i])
    ks, fk, w = [], [], []
    for b, band in enumerate(bands):
        if not (Zb[b, i] >= Z_BAND):
            continue
        for k in range(int(np.ceil(band.lo / fine)), int(np.floor(band.hi / fine)) + 1):
            hit = line_at(band, k, fine, by_excess=False)
            if hit is None:
                continue
            ks.append(k)
            fk.append((hit[0] + hit[1]) * band.df)
            w.append(1.0 / band.df**2)
    ks_a, fk_a, w_a = np.array(ks, float), np.array(fk), np.array(w)
    for _ in range(2):  # one refit without the harmonics more than 3 robust sigmas off
        if ks_a.size < 3:
            break
        rate = float((w_a * ks_a * fk_a).sum() / (w_a * ks_a**2).sum())
        res = (fk_a - ks_a * rate) * np.sqrt(w_a)
        sig = 1.4826 * np.median(np.abs(res)) or np.abs(res).max() or 1.0
        keep = np.abs(res) <= 3 * sig
        if keep.all():
            break
        ks_a, fk_a, w_a = ks_a[keep], fk_a[keep], w_a[keep]
    if ks_a.size >= 3:
        rate = float((w_a * ks_a * fk_a).sum() / (w_a * ks_a**2).sum())
        res = fk_a - ks_a * rate
        var = float((w_a * res**2).sum() / (ks_a.size - 1))
        se = float(np.sqrt(var / (w_a * ks_a**2).sum()))
        return Rate(rate, se, int(ks_a.size), "least-squares fit of the detected harmonics")
    above = np.flatnonzero(score >= score[i] / 2)
    half = 0.5 * (f[above.max()] - f[above.min()])
    return Rate(fine, float(half), 0, "half-width of the score's peak (too few harmonics)")


def profile(bands: list[_Band], rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each harmonic's standardised level (clipped) and excess at ``rate_hz``.

    Args:
        bands: the whitened bands.
        rate_hz: the wheel rate, Hz.

    Returns:
        ``(k, z, r)``: orders, clipped standardised level, whitened log power (band mean
        removed, natural-log units), for every harmonic in a band that resolves the rate.
    """
    ks, zs, rs = [], [], []
    for band in bands:
        if rate_hz < MIN_BIN_SPACING * band.df or band.hi - band.lo < MIN_BAND_BINS * band.df:
            continue
        k = np.arange(np.ceil(band.lo / rate_hz), np.floor(band.hi / rate_hz) + 1)
        idx = np.minimum(np.rint(k * rate_hz / band.df).astype(int), band.z.size - 1)
        ks.append(k)
        zs.append(band.zc[idx])
        rs.append(band.r[idx])
    if not ks:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    return np.concatenate(ks), np.concatenate(zs), np.concatenate(rs)


def tread_peak(k: np.ndarray, z: np.ndarray) -> int | None:
    """The order where the comb's envelope peaks within ``TREAD_ORDERS`` (about the pitch
    count): the moving mean of the harmonics' levels over +-``TREAD_SMOOTH`` orders.

    Args:
        k: orders.
        z: their levels.
    """
    m = (k >= TREAD_ORDERS[0]) & (k <= TREAD_ORDERS[1])
    if m.sum() < 2 * TREAD_SMOOTH + 1:
        return None
    kk, zz = k[m], z[m]
    sm = np.convolve(zz, np.ones(2 * TREAD_SMOOTH + 1) / (2 * TREAD_SMOOTH + 1), mode="same")
    inner = slice(TREAD_SMOOTH, kk.size - TREAD_SMOOTH)
    return int(kk[inner][np.argmax(sm[inner])])
