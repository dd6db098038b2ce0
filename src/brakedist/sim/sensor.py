"""The measurement chain: IEPE accelerometer (AC coupled) into a 24-bit delta-sigma ADC."""

from __future__ import annotations

import numpy as np
from scipy import signal

from brakedist.sim.params import SensorParams


def ac_couple(x_g: np.ndarray, p: SensorParams, fs: float) -> np.ndarray:
    """First-order high-pass of IEPE coupling, causal, per column.

    The sensor has been powered long before the recording starts, so the filter starts
    in its steady state for the first sample (no start-up transient; gravity is gone).

    Args:
        x_g: acceleration including gravity, g, shape (n, 3).
        p: sensor parameters.
        fs: sample rate, Hz.
    """
    sos = signal.butter(1, p.highpass_hz, btype="highpass", fs=fs, output="sos")
    zi = signal.sosfilt_zi(sos)  # steady state for a unit step
    out = np.empty_like(x_g)
    for i in range(x_g.shape[1]):
        # zi * x0 is the state after an infinitely long constant input x0: output 0.
        out[:, i], _ = signal.sosfilt(sos, x_g[:, i], zi=zi * x_g[0, i])
    return out


def antialias(x_g: np.ndarray, p: SensorParams, fs: float) -> np.ndarray:
    """The ADC's decimation filter: causal Butterworth low-pass at ``antialias_fraction * fs``.

    Args:
        x_g: acceleration, g, shape (n, 3).
        p: sensor parameters.
        fs: sample rate, Hz.
    """
    sos = signal.butter(p.antialias_order, p.antialias_fraction * fs, fs=fs, output="sos")
    return signal.sosfilt(sos, x_g, axis=0)


def quantize(x_g: np.ndarray, p: SensorParams) -> np.ndarray:
    """Clip to full scale and round to the ADC's least significant bit.

    Args:
        x_g: acceleration, g.
        p: sensor parameters.
    """
    lsb = 2 * p.full_scale_g / 2**p.bits
    return np.round(np.clip(x_g, -p.full_scale_g, p.full_scale_g) / lsb) * lsb


def measure(x_g: np.ndarray, p: SensorParams, fs: float, rng: np.random.Generator) -> np.ndarray:
    """Physical acceleration (g, with gravity) -> recorded samples (g), float32, shape (n, 3).

    Args:
        x_g: physical specific force at the mount, g, shape (n, 3).
        p: sensor parameters.
        fs: sample rate, Hz.
        rng: the sensor-noise stream.
    """
    y = antialias(ac_couple(x_g, p, fs), p, fs)
    y += p.noise_g * rng.standard_normal(y.shape)
    return quantize(y, p).astype(np.float32)
