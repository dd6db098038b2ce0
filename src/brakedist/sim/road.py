"""Road surface as a function of distance along the lane (metres), in metres of height.

Everything here lives on a uniform distance grid ``x = k * dx``; the vehicle samples it
at its wheels' positions. A road is a thing in space: it does not know about time, the
vehicle's speed or the brake, so nothing here can carry a label.
"""

from __future__ import annotations

import numpy as np

N0 = 0.1  # ISO 8608 reference spatial frequency, cycle/m


def iso8608_psd(n: np.ndarray, gd_n0: float, n0: float = N0, waviness: float = 2.0) -> np.ndarray:
    """ISO 8608 displacement PSD ``Gd(n) = Gd(n0) (n/n0)^-w``.

    Args:
        n: spatial frequency, cycle/m (> 0).
        gd_n0: level at n0, m^3 (class A: 8-32e-6, centre 16e-6).
        n0: reference spatial frequency, cycle/m.
        waviness: exponent w (2 in ISO 8608).

    Returns:
        One-sided PSD in m^2/(cycle/m) = m^3.
    """
    return gd_n0 * (np.asarray(n, dtype=float) / n0) ** (-waviness)


def synth_profile(
    rng: np.random.Generator,
    n_points: int,
    dx: float,
    gd_n0: float,
    n_min: float = 0.02,
    n_max: float = 10.0,
) -> np.ndarray:
    """Random-phase ISO 8608 profile on a grid, by inverse FFT.

    Each bin k in [n_min, n_max] gets amplitude ``sqrt(2 Gd(n_k) dn)`` and a uniform phase,
    so the one-sided PSD of the result equals Gd(n) in that band (ISO 8608 Annex).

    Args:
        rng: random generator (the road's own stream).
        n_points: grid length.
        dx: grid spacing, m.
        gd_n0: ISO 8608 level at 0.1 cycle/m, m^3.
        n_min: lowest synthesized spatial frequency, cycle/m.
        n_max: highest synthesized spatial frequency, cycle/m (shorter waves are texture).

    Returns:
        Heights, m, shape (n_points,).
    """
    freqs = np.fft.rfftfreq(n_points, d=dx)
    dn = 1.0 / (n_points * dx)
    band = (freqs >= n_min) & (freqs <= n_max)
    amp = np.zeros_like(freqs)
    amp[band] = np.sqrt(2.0 * iso8608_psd(freqs[band], gd_n0) * dn)
    phase = rng.uniform(0.0, 2.0 * np.pi, size=freqs.shape)
    spectrum = 0.5 * n_points * amp * np.exp(1j * phase)
    return np.fft.irfft(spectrum, n=n_points)


def joint_positions(
    rng: np.random.Generator, length_m: float, spacing_m: float, jitter_m: float
) -> np.ndarray:
    """Positions of transverse joints, m: a random first offset, then slabs of ~spacing.

    Args:
        rng: random generator.
        length_m: road length to cover, m.
        spacing_m: mean slab length, m (0 = no joints).
        jitter_m: slab length variation (1 sigma), m.
    """
    if spacing_m <= 0:
        return np.zeros(0)
    count = int(length_m / spacing_m) + 2
    slabs = spacing_m + jitter_m * rng.standard_normal(count)
    return rng.uniform(0.0, spacing_m) + np.concatenate([[0.0], np.cumsum(slabs)])[:count]


def joint_profile(
    x: np.ndarray,
    positions: np.ndarray,
    faulting: np.ndarray,
    width_m: float,
    depth_m: float,
) -> np.ndarray:
    """Joints: a step of ``faulting[i]`` at each joint (slab heights differ) plus the saw cut.

    Args:
        x: grid positions, m (ascending, uniform).
        positions: joint positions, m.
        faulting: step height at each joint, m (same length as positions).
        width_m: saw-cut width, m.
        depth_m: how far the tyre dips into the cut, m.

    Returns:
        Heights, m.
    """
    z = np.zeros_like(x)
    if positions.size == 0:
        return z
    idx = np.searchsorted(x, positions)
    steps = np.zeros(x.size + 1)
    np.add.at(steps, np.clip(idx, 0, x.size), faulting)
    z += np.cumsum(steps[:-1])
    # The cut: a dip of the given depth over its width (a few grid points).
    dx = x[1] - x[0]
    half = max(1, int(round(width_m / dx / 2)))
    for i in idx[(idx > half) & (idx < x.size - half)]:
        z[i - half : i + half] -= depth_m
    return z


def tining_profile(
    rng: np.random.Generator,
    x: np.ndarray,
    spacing_m: float,
    jitter_m: float,
    width_m: float,
    depth_m: float,
) -> np.ndarray:
    """Transverse tining: grooves of given width and depth at ~uniform centres.

    Args:
        rng: random generator.
        x: grid positions, m (ascending, uniform).
        spacing_m: groove centres, m (0 = no tining).
        jitter_m: centre-to-centre variation (1 sigma), m.
        width_m: groove width, m.
        depth_m: groove depth, m.

    Returns:
        Heights, m (0 on the land, -depth in a groove).
    """
    z = np.zeros_like(x)
    if spacing_m <= 0:
        return z
    length = x[-1] - x[0]
    count = int(length / spacing_m) + 2
    centres = x[0] + np.cumsum(spacing_m + jitter_m * rng.standard_normal(count))
    # Distance from each grid point to the nearest groove centre.
    idx = np.clip(np.searchsorted(centres, x), 1, count - 1)
    dist = np.minimum(np.abs(x - centres[idx - 1]), np.abs(centres[idx] - x))
    z[dist < width_m / 2] = -depth_m
    return z


def macrotexture(
    rng: np.random.Generator,
    n_points: int,
    dx: float,
    rms_m: float,
    lambda_min_m: float,
    lambda_max_m: float,
    slope: float = 0.0,
) -> np.ndarray:
    """Broadband random macrotexture: height PSD proportional to n^-slope over a band.

    ``slope`` 0 is a flat height spectrum; about 2 is what laser profiles of asphalt
    measure over 10-400 cycle/m (a robustness row of ``reproduce``). Wavelengths shorter
    than two grid steps cannot be represented; the tread envelopes them anyway (see
    :func:`envelope_first_order`), so the band is cut at 2 dx.

    Args:
        rng: random generator.
        n_points: grid length.
        dx: grid spacing, m.
        rms_m: rms height over the band, m.
        lambda_min_m: shortest wavelength, m.
        lambda_max_m: longest wavelength, m.
        slope: exponent of the height PSD's fall with spatial frequency n, -.
    """
    if rms_m <= 0:
        return np.zeros(n_points)
    freqs = np.fft.rfftfreq(n_points, d=dx)
    n_hi = min(1.0 / lambda_min_m, 0.5 / dx)
    band = (freqs >= 1.0 / lambda_max_m) & (freqs <= n_hi)
    spectrum = np.zeros(freqs.size, dtype=complex)
    spectrum[band] = np.exp(1j * rng.uniform(0.0, 2.0 * np.pi, band.sum()))
    if slope:  # amplitude ~ sqrt(PSD); skipped at 0 so a flat band keeps its exact bytes
        spectrum[band] *= freqs[band] ** (-0.5 * slope)
    z = np.fft.irfft(spectrum, n=n_points)
    return z * (rms_m / max(z.std(), 1e-30))


def envelope_moving_average(z: np.ndarray, dx: float, length_m: float) -> np.ndarray:
    """Tyre enveloping of the road profile: the average over the contact patch.

    The patch is centred on the wheel, so the value at x depends on the road within
    +-length/2 of x (the road, not the future of any signal).

    Args:
        z: heights on the grid, m.
        dx: grid spacing, m.
        length_m: contact patch length, m.
    """
    k = max(1, int(round(length_m / dx)))
    if k == 1:
        return z.copy()
    c = np.concatenate([[0.0], np.cumsum(z)])
    out = (c[k:] - c[:-k]) / k
    pad_left = (k - 1) // 2
    return np.pad(out, (pad_left, z.size - out.size - pad_left), mode="edge")


def envelope_first_order(z: np.ndarray, dx: float, length_m: float) -> np.ndarray:
    """Tread-block enveloping of texture: first-order spatial low-pass, ``1/(1 + j n L 2 pi)``.

    Args:
        z: heights on the grid, m.
        dx: grid spacing, m.
        length_m: block length L, m (corner wavelength 2 pi L).
    """
    freqs = np.fft.rfftfreq(z.size, d=dx)
    h = 1.0 / (1.0 + 1j * 2 * np.pi * freqs * length_m)
    return np.fft.irfft(np.fft.rfft(z) * h, n=z.size)
