"""Power spectra of a long recording in bounded memory: Welch averages at several resolutions.

The comb search (:mod:`brakedist.diagnose.comb`) works in octave bands; each band gets the
frequency resolution its harmonics need and no finer:

- ``df = max(floor, RTOL x f_lo)``: at high frequencies a harmonic of a wheel rate held only
  to a driver's 0.1-0.5 % is spread over that share of its frequency, so a finer bin would
  split it; 0.1 % keeps orders up to 1 / (3 RTOL) = 333 three bins apart.
- the floor: 0.25 Hz (harmonics of a 0.75 Hz wheel rate three bins apart), or coarser where
  the recording is short, so that every band averages at least ``MIN_SEGMENTS`` Hann
  segments (50 % overlap).

Samples arrive block by block; each resolution keeps at most one segment of them, so the
memory does not grow with the recording's length.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.fft import rfft
from scipy.signal import get_window

from brakedist.data.layout import BAND_TOP_FRACTION
from brakedist.errors import InputError

#: Octave bands start at 2.5 Hz x 2^k and stop at ``BAND_TOP_FRACTION`` x fs.
BAND_BASE_HZ = 2.5
#: Relative frequency resolution above the floor (see the module docstring).
RTOL = 1e-3
#: Finest resolution, Hz.
DF_MIN_HZ = 0.25
#: Fewest Welch segments a band averages (a short recording coarsens the floor instead):
#: three keep a 4 s span at 0.5 Hz, so that a 3 Hz wheel rate (13 mph) is resolved.
MIN_SEGMENTS = 3
#: Shortest recording the search accepts, s: the data layout's shortest valid span (1.5 s of
#: constant speed); the floor there is 1.33 Hz, enough for wheel rates from 4 Hz.
MIN_SECONDS = 1.5
#: Bytes of samples one FFT batch works on (segments x channels x segment length, float64):
#: the working memory of a feed is bounded in bytes, whatever the channel count.
FFT_BYTES = 16 << 20
#: Longest Welch segment, samples (16 MiB of float64 a channel): at very high sample rates
#: (above 524 kHz) the finest resolution is fs / this rather than the floor.
MAX_NPERSEG = 1 << 21
#: The most bytes every resolution's carried-over samples may hold at once (segments of up
#: to MAX_NPERSEG samples, times the channels): more channels than this allows must be
#: chosen with ``--channel``.
BUFFER_BYTES = 256 << 20


def band_edges(fs: float) -> np.ndarray:
    """Octave band edges from ``BAND_BASE_HZ`` up to ``BAND_TOP_FRACTION`` x fs, Hz.

    Args:
        fs: sample rate, Hz.
    """
    top = BAND_TOP_FRACTION * fs
    edges = [BAND_BASE_HZ]
    while edges[-1] * 2 < top:
        edges.append(edges[-1] * 2)
    if top / edges[-1] < 1.25 and len(edges) > 1:  # a sliver of a band joins the one below
        edges.pop()
    edges.append(top)
    return np.asarray(edges, float)


def resolution_floor_hz(n: int, fs: float) -> float:
    """The finest resolution a recording of ``n`` samples affords (``MIN_SEGMENTS``), Hz.

    Args:
        n: samples.
        fs: sample rate, Hz.
    """
    return max(DF_MIN_HZ, (MIN_SEGMENTS + 1) / 2 / (n / fs))


class _Welch:
    """Running Welch average of one resolution, summed over channels."""

    def __init__(self, nperseg: int):
        self.n = nperseg
        self.hop = nperseg // 2
        self.win = get_window("hann", nperseg).astype(np.float64)
        self.acc = np.zeros(nperseg // 2 + 1)
        self.count = 0
        self.buf: np.ndarray | None = None

    def feed(self, x: np.ndarray) -> None:
        buf = x if self.buf is None else np.concatenate([self.buf, x])
        k = (buf.shape[0] - self.n) // self.hop + 1 if buf.shape[0] >= self.n else 0
        if k > 0:
            view = sliding_window_view(buf, self.n, axis=0)[:: self.hop][:k]  # (k, C, n)
            # Segments and channels per FFT by bytes: one (k, C, n) batch at a time.
            c = view.shape[1]
            per_c = max(1, min(c, FFT_BYTES // (8 * self.n)))
            per_k = max(1, FFT_BYTES // (8 * self.n * per_c))
            for a in range(0, k, per_k):
                for j in range(0, c, per_c):
                    seg = view[a : a + per_k, j : j + per_c]
                    seg = (seg - seg.mean(axis=-1, keepdims=True)) * self.win
                    self.acc += (np.abs(rfft(seg, axis=-1)) ** 2).sum(axis=(0, 1))
            self.count += k
        self.buf = buf[k * self.hop :].copy()

    def psd(self, fs: float) -> np.ndarray:
        """One-sided power spectral density, (unit^2)/Hz, summed over channels."""
        return 2.0 * self.acc / max(self.count, 1) / (fs * float((self.win**2).sum()))


@dataclass
class Level:
    """What the samples themselves say: range, clipping, silence (per channel)."""

    peak: np.ndarray  # max |x|
    low: np.ndarray  # min x
    high: np.ndarray  # max x
    at_peak: np.ndarray  # samples within 1e-6 of the running peak (a flat top)
    at_full_scale: np.ndarray  # samples at the format's full scale (PCM only)
    sumsq: np.ndarray
    n: int = 0

    @classmethod
    def empty(cls, c: int) -> Level:
        z = np.zeros(c)
        return cls(z.copy(), np.full(c, np.inf), np.full(c, -np.inf), z.copy(), z.copy(), z.copy())

    def feed(self, x: np.ndarray, full_scale: float | None) -> None:
        a = np.abs(x)
        m = a.max(axis=0)
        # A flat top holds the peak for consecutive samples; a sine's crests, each one
        # sample, do not count (a float sine at half scale is not clipped).
        top = a >= (m * (1 - 1e-6))
        near = top & (np.roll(top, 1, axis=0) | np.roll(top, -1, axis=0))
        grew = m > self.peak * (1 + 1e-6)
        same = ~grew & (m >= self.peak * (1 - 1e-6))
        self.at_peak = np.where(grew, near.sum(0), self.at_peak + np.where(same, near.sum(0), 0))
        self.peak = np.maximum(self.peak, m)
        self.low = np.minimum(self.low, x.min(axis=0))
        self.high = np.maximum(self.high, x.max(axis=0))
        if full_scale is not None:
            # Within two steps of 16-bit full scale (int16 tops out at 32767/32768).
            self.at_full_scale += (a >= full_scale * (1 - 2.0**-14)).sum(axis=0)
        self.sumsq += (x * x).sum(axis=0)
        self.n += x.shape[0]


@dataclass
class Spectra:
    """Welch spectra of a recording at the resolutions its bands use.

    Attributes:
        fs: sample rate, Hz.
        n: samples per channel.
        edges: band edges, Hz.
        band_nperseg: each band's segment length (its resolution is fs / nperseg), samples.
        psd: segment length -> one-sided PSD summed over the channels, (unit^2)/Hz.
        segments: segment length -> segments averaged.
        level: range, clipping and silence of the channels.
    """

    fs: float
    n: int
    edges: np.ndarray
    band_nperseg: list[int]
    psd: dict[int, np.ndarray] = field(default_factory=dict)
    segments: dict[int, int] = field(default_factory=dict)
    level: Level | None = None

    def df(self, nperseg: int) -> float:
        """Bin width of a resolution, Hz."""
        return self.fs / nperseg


def plan(fs: float, n: int, df_floor_hz: float | None = None) -> tuple[np.ndarray, list[int]]:
    """Band edges and each band's segment length.

    Args:
        fs: sample rate, Hz.
        n: samples per channel.
        df_floor_hz: the finest resolution, Hz (None: :func:`resolution_floor_hz`); the
            evidence script gives every recording the same so that their tone-to-background
            ratios compare (a tone's share of a bin grows as the bin narrows).
    """
    floor = (
        resolution_floor_hz(n, fs)
        if df_floor_hz is None
        else max(df_floor_hz, resolution_floor_hz(n, fs))
    )
    edges = band_edges(fs)
    nper = [max(16, min(n, MAX_NPERSEG, int(fs / max(floor, RTOL * lo)))) for lo in edges[:-1]]
    return edges, nper


def check_budget(nper: list[int], channels: int) -> None:
    """Refuse a plan whose carried-over segments would not fit :data:`BUFFER_BYTES`.

    Args:
        nper: the bands' segment lengths.
        channels: channels summed.

    Raises:
        InputError: too many channels at this resolution (choose one with ``--channel``).
    """
    need = 8 * channels * sum(set(nper))
    if need > BUFFER_BYTES:
        raise InputError(
            f"{channels} channels at this resolution need {need / 2**20:.0f} MiB of buffers "
            f"(at most {BUFFER_BYTES >> 20}); choose channels with --channel"
        )


#: The largest sample magnitude the spectra take: squares of samples over a segment of
#: MAX_NPERSEG stay far inside float64 (a finite float32 1e38 would overflow to inf).
MAX_SAMPLE = 1e100


def _check_finite(b: np.ndarray, start: int) -> None:
    """Refuse a NaN, an infinity or a sample too large to square (one line, its frame)."""
    bad = ~(np.abs(b) <= MAX_SAMPLE)  # NaN compares false
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise InputError(
            f"sample {start + int(i)} of channel {int(j)} is {b[i, j]:g}: the spectra need "
            f"finite samples of magnitude at most {MAX_SAMPLE:g}"
        )


def welch_spectra(
    blocks: Iterable[np.ndarray],
    fs: float,
    n: int,
    full_scale: float | None = None,
    df_floor_hz: float | None = None,
) -> Spectra:
    """Stream blocks through every band's Welch average.

    Args:
        blocks: ``(m, C)`` float64 blocks of the selected channels, in time order.
        fs: sample rate, Hz.
        n: samples per channel (from the header), for the plan.
        full_scale: the format's clipping magnitude, if it has one.
        df_floor_hz: see :func:`plan`.

    Raises:
        InputError: shorter than ``MIN_SECONDS``.
    """
    if n / fs < MIN_SECONDS:
        raise InputError(
            f"{n / fs:.3g} s of samples: the comb search needs at least {MIN_SECONDS:g} s"
        )
    edges, nper = plan(fs, n, df_floor_hz)
    acc = {k: _Welch(k) for k in sorted(set(nper))}
    level = None
    frame = 0
    for b in blocks:
        if b.shape[0] == 0:
            continue
        _check_finite(b, frame)
        frame += b.shape[0]
        if level is None:
            level = Level.empty(b.shape[1])
            check_budget(nper, b.shape[1])
        level.feed(b, full_scale)
        for w in acc.values():
            w.feed(b)
    out = Spectra(fs, n, edges, nper, level=level)
    for k, w in acc.items():
        out.psd[k] = w.psd(fs)
        out.segments[k] = w.count
    return out
