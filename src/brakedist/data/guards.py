"""Input guards: a flag per prediction for input the model was not made for.

Flags (what :mod:`brakedist.deploy.intervals` does with them: ``WITHHOLD`` / ``WIDEN``):

- ``nonfinite``: a NaN or inf sample in the window; no prediction is made.
- ``clipped``: a sample at the sensor's range (the simulator's PCB 356A02 reads +-500 g,
  ``sim.params.SensorParams.full_scale_g``; the calibration carries the value).
- ``flat``: a channel holding one value for :data:`FLAT_RUN` samples or more (a dead or
  stuck channel; with 0.5 mg of noise and a 60 ug ADC step two equal neighbours are rare,
  64 in a row do not happen).
- ``resampled``: the input came at another sample rate and was resampled with
  ``scipy.signal.resample_poly`` (rates within :data:`MAX_RATE_DEVIATION` and a ratio of
  small integers); a rate farther off is refused (:class:`InputError`).
- ``ood_spectrum``: the window's spectrum is far from every training session's (see
  :func:`fit_reference`).
- ``ood_label``: the prediction lies outside the training labels' range.
- ``nonfinite_prediction``: the model gave NaN or an infinity for a finite window (the
  estimate is then null: JSON has no NaN).

Everything here is numpy/scipy: it runs under the torch-free runtime.
"""

from __future__ import annotations

from fractions import Fraction
from functools import lru_cache

import numpy as np

from brakedist.data.layout import BAND_TOP_FRACTION
from brakedist.errors import InputError, excerpt
from brakedist.stats.conformal import finite_real

#: The sensor's range, g: the simulator's ``SensorParams.full_scale_g`` (+-5 V at 10 mV/g;
#: not imported from ``brakedist.sim``, which the torch-free runtime does not ship; a test
#: checks they agree). ``brakedist calibrate --full-scale-g`` records another sensor's.
FULL_SCALE_G = 500.0
#: A run of this many equal samples in one channel is a flat line.
FLAT_RUN = 64
#: A sample within this fraction of the full scale counts as clipped.
CLIP_FRACTION = 0.999
#: Largest relative deviation of the input's sample rate from the model's that is resampled.
MAX_RATE_DEVIATION = 0.10
#: Largest numerator/denominator of the resampling ratio (25.6 kS/s -> 25 kS/s is 125/128).
MAX_RATIO_TERM = 1000
#: Spectral reference: Welch segment (samples), lowest band edge (Hz), band growth; the
#: top is the contract's BAND_TOP_FRACTION of the rate.
WELCH_SEGMENT = 1024
BAND_LO_HZ = 100.0
BAND_GROWTH = 1.03
#: The OOD threshold: this many times the largest distance seen on calibration windows.
OOD_MARGIN = 1.25


def rate_ratio(rate: float, model_rate: float, tol: float = 1e-6) -> tuple[int, int] | None:
    """``(up, down)`` to bring ``rate`` to ``model_rate``; None when they are equal.

    The ratio with the smallest terms (up to 10, then 100, then :data:`MAX_RATIO_TERM`)
    that lands within ``tol`` of the model's rate is taken: 25.6 kS/s -> 25 kS/s is 125/128.

    Args:
        rate: the input's sample rate, Hz.
        model_rate: the model's, Hz.
        tol: relative tolerance (a rate read off a clock of few decimals needs more).

    Raises:
        InputError: a rate too far from the model's, or not a ratio of small integers.
    """
    if abs(rate - model_rate) <= tol * model_rate:
        return None
    if not np.isfinite(rate) or rate <= 0 or abs(rate / model_rate - 1) > MAX_RATE_DEVIATION:
        raise InputError(
            f"sampled at {rate:g} Hz; the model was trained at {model_rate:g} Hz, and only "
            f"rates within {MAX_RATE_DEVIATION:.0%} of it are resampled "
            f"(brakedist import --sample-rate {model_rate:g} converts a data set)"
        )
    for max_term in (10, 100, MAX_RATIO_TERM):
        fr = Fraction(model_rate / rate).limit_denominator(max_term)
        if fr.numerator <= MAX_RATIO_TERM and abs(fr * rate - model_rate) <= tol * model_rate:
            return fr.numerator, fr.denominator
    raise InputError(
        f"sampled at {rate:g} Hz: no ratio of integers up to {MAX_RATIO_TERM} brings it "
        f"to the model's {model_rate:g} Hz"
    )


def resample(sig: np.ndarray, rate: float, model_rate: float) -> tuple[np.ndarray, bool]:
    """A session's samples at the model's rate.

    Args:
        sig: (n, 3) samples in g.
        rate: their sample rate, Hz.
        model_rate: the model's, Hz.

    Returns:
        ``(samples, resampled)``: float32 (m, 3), and whether they were resampled.

    Raises:
        InputError: see :func:`rate_ratio`.
    """
    # scipy.signal (~0.3 s to import) only for input at another rate.
    from scipy.signal import resample_poly

    r = rate_ratio(rate, model_rate)
    if r is None:
        return sig, False
    up, down = r
    return resample_poly(np.asarray(sig, np.float64), up, down, axis=0).astype(np.float32), True


def _longest_run(x: np.ndarray) -> np.ndarray:
    """Longest run of equal consecutive values along the last axis: (n, c, L) -> (n, c)."""
    same = x[..., 1:] == x[..., :-1]  # (n, c, L-1)
    if same.shape[-1] == 0:
        return np.ones(x.shape[:-1], dtype=np.int64)
    # Run lengths by cumulative sums reset at every change.
    c = np.cumsum(same, axis=-1)
    reset = np.where(~same, c, 0)
    run = c - np.maximum.accumulate(reset, axis=-1)
    return run.max(axis=-1) + 1


def signal_flags(x: np.ndarray, full_scale_g: float = FULL_SCALE_G) -> list[list[str]]:
    """The flags a window earns from its samples alone (nonfinite, clipped, flat).

    Args:
        x: (n, 3, L) windows in g.
        full_scale_g: the sensor's range, g.

    Returns:
        One list of flags per window.
    """
    x = np.asarray(x)
    finite = np.isfinite(x).all(axis=(1, 2))
    with np.errstate(invalid="ignore"):
        clipped = (np.abs(np.where(np.isfinite(x), x, 0)) >= CLIP_FRACTION * full_scale_g).any(
            axis=(1, 2)
        )
    flat = (_longest_run(x) >= FLAT_RUN).any(axis=1)
    out = []
    for f, c, fl in zip(finite.tolist(), clipped.tolist(), flat.tolist(), strict=True):
        flags = []
        if not f:
            flags.append("nonfinite")
        if c:
            flags.append("clipped")
        if fl:
            flags.append("flat")
        out.append(flags)
    return out


def band_edges(fs: float) -> np.ndarray:
    """Edges (Hz) of the spectral reference's bands: 3 % wide, at least two Welch bins.

    Args:
        fs: sample rate, Hz.
    """
    top = BAND_TOP_FRACTION * fs
    step = 2 * fs / WELCH_SEGMENT
    e = [BAND_LO_HZ]
    while e[-1] < top:
        e.append(min(top, max(e[-1] * BAND_GROWTH, e[-1] + step)))
    return np.asarray(e)


@lru_cache(maxsize=8)
def _band_matrix(fs: float) -> np.ndarray:
    """(F, B) averaging matrix from Welch bins to bands (each band's bins weighted 1/count)."""
    edges = band_edges(fs)
    f = np.fft.rfftfreq(WELCH_SEGMENT, 1 / fs)
    idx = np.searchsorted(edges, f, side="right") - 1  # band of each bin; -1 / B outside
    nb = edges.size - 1
    ok = np.flatnonzero((idx >= 0) & (idx < nb))
    m = np.zeros((f.size, nb), dtype=np.float32)
    m[ok, idx[ok]] = 1.0
    return m / np.maximum(m.sum(0, keepdims=True), 1.0)


def log_spectrum(x: np.ndarray, fs: float) -> np.ndarray:
    """Band levels of windows in dB: Welch's average of Hann periodograms (segments of
    :data:`WELCH_SEGMENT`, half overlapping), power summed over the three axes.

    Averaging segments makes a window's level in a band steady to about 1 dB, where one
    periodogram of the whole window scatters by 3 dB; resolution (24 Hz) is the price.

    Args:
        x: (n, 3, L) finite windows in g, L >= :data:`WELCH_SEGMENT`.
        fs: sample rate, Hz.

    Returns:
        (n, B) float32, B bands of :func:`band_edges`.
    """
    p = _welch(np.asarray(x, np.float32), float(fs)).sum(axis=1)  # (n, F)
    return (10 * np.log10(p @ _band_matrix(float(fs)) + 1e-20)).astype(np.float32)


def _welch(x: np.ndarray, fs: float) -> np.ndarray:
    """Welch's power spectral density along the last axis, as ``scipy.signal.welch`` gives
    it with ``nperseg=WELCH_SEGMENT`` and its defaults (periodic Hann, half overlap, each
    segment's mean removed, one-sided density, mean of the segments); written with NumPy
    because the stream calls it once a hop, where SciPy's checks cost 4x the arithmetic
    (tests/test_guards.py compares the two)."""
    n, step = WELCH_SEGMENT, WELCH_SEGMENT // 2
    k = (x.shape[-1] - n) // step + 1
    view = np.lib.stride_tricks.sliding_window_view(x, n, axis=-1)
    frames = view[..., : (k - 1) * step + 1 : step, :]
    frames = frames - frames.mean(axis=-1, keepdims=True)
    w = _hann(n)
    p = np.abs(np.fft.rfft(frames * w, axis=-1)) ** 2 / np.float32(fs * (w * w).sum())
    p[..., 1:-1] *= 2  # one-sided: every bin but DC and Nyquist (n is even) twice
    return p.mean(axis=-2)


@lru_cache(maxsize=4)
def _hann(n: int) -> np.ndarray:
    """The periodic Hann window (``scipy.signal.get_window("hann", n)``), float32."""
    return (0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n) / n)).astype(np.float32)


def ood_distance(spec: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """RMS dB distance of each window's spectrum to the nearest reference spectrum.

    Args:
        spec: (n, B) window spectra (:func:`log_spectrum`).
        reference: (R, B) reference spectra.

    Returns:
        (n,) distances, dB.
    """
    spec = np.asarray(spec, np.float64)
    ref = np.asarray(reference, np.float64)
    # |a - b|^2 = |a|^2 + |b|^2 - 2 a.b: one matrix product, no (n, R, B) temporary.
    d2 = (spec**2).sum(1)[:, None] + (ref**2).sum(1)[None, :] - 2 * spec @ ref.T
    return np.sqrt(np.maximum(d2.min(axis=1), 0) / spec.shape[1])


def fit_reference(
    train_spectra: np.ndarray,
    train_session: np.ndarray,
    calib_spectra: np.ndarray,
    fs: float,
    length: int,
) -> dict:
    """The compact spectral reference stored in the calibration JSON.

    The reference is one mean spectrum per training session (what the model learnt from);
    the threshold is :data:`OOD_MARGIN` times the largest distance of a held-out
    calibration window to it, so calibration sessions (the same car, held out) sit below it
    by construction, and fresh sessions of the car should too.

    Args:
        train_spectra: (N, B) spectra of training windows.
        train_session: (N,) their sessions.
        calib_spectra: (M, B) spectra of calibration windows.
        fs: sample rate, Hz.
        length: window length.

    Returns:
        ``{"sample_rate", "window_length", "reference_db": [[...]], "threshold_db",
        "calibration_max_db", "margin"}``.
    """
    ids = np.unique(train_session)
    ref = np.stack([train_spectra[train_session == s].mean(0) for s in ids])
    d = ood_distance(calib_spectra, ref)
    return {
        "sample_rate": float(fs),
        "window_length": int(length),
        "reference_db": np.round(ref, 2).tolist(),
        "threshold_db": float(OOD_MARGIN * d.max()),
        "calibration_max_db": float(d.max()),
        "calibration_p99_db": float(np.percentile(d, 99)),
        "margin": OOD_MARGIN,
    }


def window_flags(
    x: np.ndarray,
    pred_ft: np.ndarray | None,
    calibration: dict | None,
    fs: float,
    *,
    resampled: bool = False,
    full_scale_g: float | None = None,
) -> list[list[str]]:
    """Every flag of each window: the signal's, the spectrum's and the prediction's.

    Args:
        x: (n, 3, L) windows in g.
        pred_ft: (n,) predictions, or None where the model was not run (a NaN for a
            finite window is flagged ``nonfinite_prediction``).
        calibration: the calibration JSON (None: only the signal and rate flags).
        fs: the model's sample rate, Hz.
        resampled: the windows were resampled to ``fs``.
        full_scale_g: the sensor's range (default: the calibration's, else 500 g).

    Returns:
        One sorted list of flags per window.
    """
    # Samples or outputs near float's range overflow in the spectra: flagged, not warned.
    with np.errstate(all="ignore"):
        return _window_flags(x, pred_ft, calibration or {}, fs, resampled, full_scale_g)


def _window_flags(x, pred_ft, cal: dict, fs: float, resampled: bool, full_scale_g) -> list:
    fsg = full_scale_g if full_scale_g is not None else float(cal.get("full_scale_g", FULL_SCALE_G))
    flags = signal_flags(x, fsg)
    ood = cal.get("ood") or {}
    good = np.array(["nonfinite" not in f for f in flags], dtype=bool)
    if ood.get("reference_db") and good.any():
        d = ood_distance(log_spectrum(x[good], fs), np.asarray(ood["reference_db"]))
        for i, di in zip(np.flatnonzero(good).tolist(), d.tolist(), strict=True):
            if di > float(ood["threshold_db"]):
                flags[i].append("ood_spectrum")
    lr = cal.get("label_range_ft")
    if pred_ft is not None:
        lo, hi = (float(lr[0]), float(lr[1])) if lr else (-np.inf, np.inf)
        for i, p in enumerate(np.asarray(pred_ft, float).tolist()):
            if not np.isfinite(p):
                if good[i]:  # the model ran on a finite window and gave no number
                    flags[i].append("nonfinite_prediction")
            elif not lo <= p <= hi:
                flags[i].append("ood_label")
    if resampled:
        for f in flags:
            f.append("resampled")
    return [sorted(f) for f in flags]


def check_reference(ood: dict) -> None:
    """A calibration's spectral reference, where it has one: finite dB levels, one per band
    of its own rate, and a window of at least one Welch segment.

    Args:
        ood: calibration.json's ``ood`` object.

    Raises:
        InputError: a reference that does not fit its own bands (one line).
    """
    if ood.get("reference_db") is None:
        return
    try:
        _check_reference(ood)
    except (KeyError, TypeError, ValueError) as err:
        raise InputError(f"bad calibration record ({type(err).__name__}: {err})") from None


def _check_reference(ood: dict) -> None:
    rate = finite_real(ood.get("sample_rate"), "ood sample_rate")
    if not 1.0 <= rate <= 1e7:
        raise ValueError(f"ood sample_rate {rate:g} Hz is out of range")
    finite_real(ood.get("threshold_db"), "ood threshold_db")
    length = ood.get("window_length", WELCH_SEGMENT)
    if isinstance(length, bool) or not isinstance(length, int) or length < WELCH_SEGMENT:
        raise ValueError(f"ood window_length {excerpt(str(length), 30)} is not a window")
    ref = ood["reference_db"]
    bands = band_edges(rate).size - 1
    if not isinstance(ref, list) or not 1 <= len(ref) <= 100_000:
        raise ValueError("ood reference_db must be a list of spectra")
    for row in ref:
        if not isinstance(row, list) or len(row) != bands:
            raise ValueError(f"ood reference_db spectra must have {bands} bands")
        for v in row:
            finite_real(v, "ood reference_db level")
