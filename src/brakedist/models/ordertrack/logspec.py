"""Log-frequency spectra and template matching for :mod:`brakedist.models.ordertrack`.

On a log-frequency axis a speed change is a shift: these helpers compute whitened log
spectra with band levels, shift them by (fractional) bins, average them into a template and
find the shift that best matches a template, with a parabolic sub-bin peak.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
from scipy.fft import irfft, next_fast_len, rfft
from scipy.ndimage import uniform_filter1d

from brakedist.data.layout import BAND_TOP_FRACTION
from brakedist.models.ordertrack.context import held_mask

N_BANDS = 48  # band levels per axis for the surface and coarse-speed regressions


def log_axis(lo: float, hi: float, du: float) -> np.ndarray:
    """The log grid's bins: natural-log frequencies from ``lo`` (Hz) up to ``hi``, ``du``
    apart, ``hi`` itself left out. The one place the grid's bins are made, so every reader
    of a grid counts them alike."""
    return np.arange(np.log(lo), np.log(hi), du)


def spectra(x: np.ndarray, fs: float, cfg: Any, lo: float, hi: float):
    """:func:`spectra_of` with the precision the settings ask for (``precise_levels``)."""
    return spectra_of(x, fs, cfg, lo, hi, bool(getattr(cfg, "precise_levels", False)))


def spectra_of(x: np.ndarray, fs: float, cfg: Any, lo: float, hi: float, precise: bool):
    """Whitened log spectra on the log grid and band levels of windows.

    Args:
        x: (N, 3, L) windows in g.
        fs: sample rate, Hz.
        cfg: the tracker's settings (an ``OrderTrackConfig``: ``du``, ``n_fft``, ``smooth``).
        lo: lowest grid frequency, Hz.
        hi: highest grid frequency, Hz.
        precise: the power (scaled in float64) and the band levels' running sums in
            float64, each window tapered over the samples it holds (a context tracker's
            windows, whose leading samples may be NaN); False: float32 for windows without
            NaN, as the quarter-second tracker has always read them (its files predict as
            before).

    Returns:
        ``(S, feats)``: (N, 3, U) float32 whitened log power, (N, 3 * N_BANDS) band levels.
    """
    n = x.shape[0]
    nfft = max(cfg.n_fft, 1 << int(np.ceil(np.log2(x.shape[-1]))))
    u = log_axis(lo, hi, cfg.du)
    f = np.arange(nfft // 2 + 1) * fs / nfft
    pos = np.interp(np.exp(u), f, np.arange(f.size))
    i0 = np.minimum(np.floor(pos).astype(int), f.size - 2)
    a = (pos - i0).astype(np.float32)
    edges = np.searchsorted(
        f, np.geomspace(10.0, min(10_000.0, BAND_TOP_FRACTION * fs), N_BANDS + 1)
    )
    width = np.maximum(edges[1:] - edges[:-1], 1)
    hann = _hann(x.shape[-1])
    S = np.empty((n, 3, u.size), np.float32)
    feats = np.empty((n, 3, N_BANDS), np.float32)
    for s in range(0, n, 64):  # 64 windows at a time: ~25 MB of spectrum
        xx = np.asarray(x[s : s + 64], np.float32)
        if precise or not np.isfinite(xx).all():  # a context's: each its own taper
            p = _short_power(xx, nfft, hann)
            if not precise:
                p = p.astype(np.float32)
        else:
            xx = (xx - xx.mean(-1, keepdims=True)) * hann
            p = np.abs(np.fft.rfft(xx, n=nfft, axis=-1)) ** 2
        cs = np.concatenate([np.zeros(p.shape[:-1] + (1,)), np.cumsum(p, -1)], -1)
        feats[s : s + 64] = np.log((cs[..., edges[1:]] - cs[..., edges[:-1]]) / width + 1e-14)
        lp = np.log(p + 1e-14).astype(np.float32)
        S[s : s + 64] = lp[..., i0] * (1 - a) + lp[..., i0 + 1] * a
    k = max(1, int(cfg.smooth / cfg.du))
    S -= uniform_filter1d(S, 2 * k + 1, axis=-1, mode="nearest")
    S /= S.std(-1, keepdims=True) + 1e-9
    return S, feats.reshape(n, -1)


@lru_cache(maxsize=8)
def _hann(length: int) -> np.ndarray:
    """The Hann taper of ``length`` samples, float32, made once per length (a stream reads
    every hop at the same length; read-only, as it is shared between calls)."""
    h = np.hanning(length).astype(np.float32)
    h.flags.writeable = False
    return h


def _short_power(xx: np.ndarray, nfft: int, hann: np.ndarray) -> np.ndarray:
    """Power spectra of windows whose first samples are NaN (a context the span did not hold):
    each tapered by a Hann window over its own samples, scaled by the full taper's energy over
    its own, so that a level (a band feature) does not depend on how much context there was.

    Args:
        xx: (B, 3, L) windows; what each holds is its finite run up to its end
            (:func:`~brakedist.models.ordertrack.context.held_mask`).
        nfft: FFT size.
        hann: the full window's taper, (L,).

    Returns:
        (B, 3, nfft // 2 + 1) power.
    """
    length = xx.shape[-1]
    have = held_mask(xx)
    first = np.argmax(have, axis=-1)  # index of the first sample held
    m = (length - first)[:, None]  # samples held
    t = (np.arange(length)[None, :] - first[:, None]) / np.maximum(m - 1, 1)
    taper = np.where(have, 0.5 - 0.5 * np.cos(2 * np.pi * t), 0.0).astype(np.float32)
    z = np.where(have[:, None, :], xx, 0.0)
    mean = z.sum(-1, keepdims=True) / m[:, None]
    z = np.where(have[:, None, :], z - mean, 0.0) * taper[:, None, :]
    energy = (taper.astype(np.float64) ** 2).sum(-1)
    gain = (hann.astype(np.float64) ** 2).sum() / np.maximum(energy, 1e-12)
    return np.abs(np.fft.rfft(z, n=nfft, axis=-1)) ** 2 * gain[:, None, None]


def shift(S: np.ndarray, bins: np.ndarray) -> np.ndarray:
    """``S(u + bins)`` per row, linearly interpolated; NaN where it leaves the grid.

    Each row moves by one shift, so its read is a slice: the integer part of the shift picks
    where it starts, the fraction weighs it with its neighbour (a row at a time, no
    (N, C, U) index arrays).

    Args:
        S: (N, C, U), or (C, U): one row moved by each of the N shifts (a template moved
            to each window's speed, without N copies of it).
        bins: (N,) fractional shifts.
    """
    bins = np.asarray(bins, float)
    n = len(bins)
    c, u = S.shape[-2:]
    k0 = np.floor(bins).astype(int)
    frac = (bins - k0).astype(np.float32)
    dtype = np.result_type(S.dtype, np.float32)
    out = np.empty((n, c, u), dtype)  # each row's NaN is written below, once
    for r in range(n):
        k = int(k0[r])
        lo, hi = max(0, -k), min(u, u - 1 - k)  # i0 = j + k and i0 + 1 on the grid
        row = S if S.ndim == 2 else S[r]
        if hi > lo:
            a = frac[r]
            out[r, :, lo:hi] = (
                row[:, lo + k : hi + k] * (1 - a) + row[:, lo + k + 1 : hi + k + 1] * a
            )
        else:
            lo = hi = 0
        out[r, :, :lo] = np.nan
        out[r, :, hi:] = np.nan
    return out


def _shift_reference(S: np.ndarray, bins: np.ndarray) -> np.ndarray:
    """:func:`shift` by index arrays (the first implementation; the tests compare them)."""
    n, c, u = S.shape
    idx = np.arange(u)[None, :] + bins[:, None]
    i0 = np.floor(idx).astype(int)
    a = (idx - i0).astype(np.float32)[:, None, :]
    inside = ((i0 >= 0) & (i0 + 1 < u))[:, None, :]
    i0 = np.clip(i0, 0, u - 2)[:, None, :].repeat(c, 1)
    out = np.take_along_axis(S, i0, 2) * (1 - a) + np.take_along_axis(S, i0 + 1, 2) * a
    return np.where(inside, out, np.nan)


def template(S: np.ndarray, bins: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted mean of the rows moved to the reference speed (0 where few rows reach)."""
    z = shift(S, bins)
    ok = ~np.isnan(z)
    num = (np.where(ok, z, 0.0) * w[:, None, None]).sum(0)
    den = (ok * w[:, None, None]).sum(0)
    t = num / np.maximum(den, 1e-12)
    t[den < 0.3 * w.sum()] = 0.0
    return t.astype(np.float32)


def shift_scores(S, T, kmin, kmax, band, method: str = "fft"):
    """``sum_band S(u) T(u - k)`` / band width for each row and each shift ``kmin..kmax``.

    For every shift at once this is a cross-correlation of the template with each row's
    band: ``method="fft"`` computes it as one (float64) FFT product per row, summed over the
    axes before the inverse transform; ``"direct"`` sums each shift's products in turn (the
    reference: one einsum a shift, about 1,000 shifts a window, 3-10x slower).

    Args:
        S: (N, C, U) whitened spectra.
        T: (C, U) template in reference coordinates.
        kmin: lowest shift, bins.
        kmax: highest shift, bins.
        band: (b0, b1) grid indices of the correlated band.
        method: ``"fft"`` or ``"direct"``.

    Returns:
        (N, kmax - kmin + 1) float32 scores; -1e6 where the template leaves the grid.
    """
    n, _, u = S.shape
    b0, b1 = band
    ks = np.arange(kmin, kmax + 1)
    start = b0 - ks  # where in T the band's first bin lands at each shift
    ok = (start >= 0) & (start + (b1 - b0) <= u)
    scores = np.full((n, ks.size), -1e6, np.float32)
    if method == "direct":
        sb = S[:, :, b0:b1]
        for j in np.flatnonzero(ok):
            t = T[:, start[j] : start[j] + b1 - b0]
            scores[:, j] = np.einsum("ncu,cu->n", sb, t) / (b1 - b0)
        return scores
    if method != "fft":
        raise ValueError(f"method must be 'fft' or 'direct', got {method!r}")
    if not ok.any():
        return scores
    nfft = next_fast_len(u, real=True)  # no wrap: every read of T ends before bin u
    Tf = rfft(np.asarray(T, np.float64), nfft, axis=-1)
    for s in range(0, n, 64):  # bounded memory: 64 rows of 3 spectra at a time
        Sf = rfft(np.asarray(S[s : s + 64, :, b0:b1], np.float64), nfft, axis=-1)
        corr = irfft((Sf.conj() * Tf).sum(1), nfft, axis=-1)
        scores[s : s + 64, ok] = corr[:, start[ok]] / (b1 - b0)
    return scores


def peak_of(scores, kmin, center=None, halfwidth=None):
    """The best shift (sub-bin, by a parabola through the peak) of each row of
    :func:`shift_scores`, within ``halfwidth`` bins of ``center`` where given.

    Args:
        scores: (N, K) scores of the shifts ``kmin .. kmin + K - 1``.
        kmin: lowest shift, bins.
        center: (N,) centre of the allowed shifts, bins (None: all).
        halfwidth: allowed distance from ``center``, bins (a number or (N,)).

    Returns:
        ``(k, peak)``: (N,) shifts and (N,) peak correlations.
    """
    n, nk = scores.shape
    ks = np.arange(kmin, kmin + nk)
    if center is not None:
        # Finite penalty, not -inf, so the parabola below stays defined at the edge.
        half = np.broadcast_to(np.asarray(halfwidth, float), center.shape)[:, None]
        scores = np.where(np.abs(ks[None, :] - center[:, None]) > half, scores - 1e3, scores)
    j = np.clip(np.argmax(scores, 1), 1, nk - 2)
    r = np.arange(n)
    y0, y1, y2 = scores[r, j - 1], scores[r, j], scores[r, j + 1]
    den = y0 - 2 * y1 + y2
    off = np.clip(
        np.where(np.abs(den) > 1e-12, 0.5 * (y0 - y2) / np.where(den == 0, 1, den), 0), -0.5, 0.5
    )
    return ks[j] + off, y1


def best_shift(S, T, kmin, kmax, band, center=None, halfwidth=None):
    """The shift ``k`` (bins, sub-bin) maximising ``sum_band S(u) T(u - k)`` for each row:
    :func:`peak_of` of :func:`shift_scores` (the arguments are theirs).

    Returns:
        ``(k, peak)``: (N,) shifts and (N,) peak correlations.
    """
    return peak_of(shift_scores(S, T, kmin, kmax, band), kmin, center, halfwidth)
