"""Tyre excitation as a function of the wheel's rolled distance, metres -> newtons.

Rolling without slip ties the tyre's angle to the road position, so these are functions
of position too; their temporal frequency is position frequency times speed, which is
how the speed gets into the signal: the tread-pitch tone sits at ``v / pitch_length``.
"""

from __future__ import annotations

import numpy as np


def circumference(rolling_radius_m: float) -> float:
    """Rolled distance per revolution, m."""
    return 2.0 * np.pi * rolling_radius_m


def wheel_rate_hz(speed_mps: float | np.ndarray, rolling_radius_m: float) -> float | np.ndarray:
    """Wheel rotation frequency, Hz (3.3/4.4/5.5 Hz at 15/20/25 mph for r = 0.323 m)."""
    return np.asarray(speed_mps) / circumference(rolling_radius_m)


def pitch_sequence(rng: np.random.Generator, pitches: int, ratios: tuple[float, ...]) -> np.ndarray:
    """Pitch lengths around the tyre as fractions of the circumference (they sum to 1).

    Manufacturers sequence two to five pitch lengths to spread the tread tone; we draw
    the sequence once per tyre.

    Args:
        rng: random generator (the vehicle's stream: one tyre for every session).
        pitches: number of pitches around the tyre.
        ratios: the relative pitch lengths used.
    """
    seq = rng.choice(np.asarray(ratios, dtype=float), size=pitches)
    return seq / seq.sum()


def pitch_excitation(s: np.ndarray, seq: np.ndarray, circ_m: float, pulse_m: float) -> np.ndarray:
    """Unit block-edge impacts at each pitch boundary, as a function of rolled distance.

    Args:
        s: rolled distance of the wheel, m (any shape).
        seq: pitch lengths as fractions of the circumference (sum 1).
        circ_m: circumference, m.
        pulse_m: width of one impact (raised cosine), m.

    Returns:
        Excitation in [0, 1], same shape as s; mean removed over a revolution.
    """
    edges = np.concatenate([[0.0], np.cumsum(seq)[:-1]]) * circ_m
    phase = np.mod(s, circ_m)
    idx = np.searchsorted(edges, phase, side="right") - 1
    # Distance to the nearest edge (wrapping around the tyre).
    nxt = np.where(idx + 1 < edges.size, edges[np.minimum(idx + 1, edges.size - 1)], circ_m)
    d = np.minimum(phase - edges[idx], nxt - phase)
    pulse = np.where(d < pulse_m / 2, 0.5 * (1 + np.cos(2 * np.pi * d / pulse_m)), 0.0)
    mean = (pulse_m / 2) * edges.size / circ_m  # exact mean of the pulse train
    return pulse - mean


def radial_force_variation(
    s: np.ndarray,
    circ_m: float,
    rfv_n: float,
    harmonics_n: tuple[float, ...] = (),
    phases_rad: np.ndarray | tuple[float, ...] = (),
) -> np.ndarray:
    """Radial force variation (tyre and wheel non-uniformity), N: a Fourier series over one
    revolution, as uniformity machines report it harmonic by harmonic.

    ``rfv_n cos(2 pi s / C) + sum_k A_k cos(2 pi k s / C + phi_k)`` for k = 2, 3, ...

    Args:
        s: rolled distance of the wheel (including its phase), m.
        circ_m: circumference, m.
        rfv_n: first-harmonic amplitude, N.
        harmonics_n: amplitudes A_k of wheel orders 2, 3, ... (entry i is order i + 2), N.
        phases_rad: their phases phi_k, rad (one per amplitude).
    """
    theta = 2 * np.pi * np.asarray(s) / circ_m
    out = rfv_n * np.cos(theta)
    for i, (amp, phi) in enumerate(zip(harmonics_n, phases_rad, strict=True)):
        if amp:
            out = out + amp * np.cos((i + 2) * theta + phi)
    return out


def imbalance_force(
    s: np.ndarray, v_mps: np.ndarray, rolling_radius_m: float, u_kg_m: float, phase_rad: float = 0.0
):
    """Vertical force of a residual wheel imbalance, N: ``U omega^2 cos(2 pi s / C + phi)``.

    A mass ``m`` at radius ``e`` on a wheel turning at ``omega = v / r`` pulls its hub with the
    centripetal force ``m e omega^2`` [rotor balancing, ISO 21940-1], rotating with the wheel:
    a first-order line whose amplitude grows with the square of the speed, unlike the radial
    force variation's, which a stiffness or runout fixes.

    Args:
        s: rolled distance of the wheel (including its phase), m.
        v_mps: the speed at each sample, m/s (same shape as s).
        rolling_radius_m: rolling radius, m.
        u_kg_m: residual imbalance ``U = m e``, kg m.
        phase_rad: where on the wheel the imbalance sits, rad.
    """
    omega = np.asarray(v_mps) / rolling_radius_m
    return u_kg_m * omega**2 * np.cos(np.asarray(s) / rolling_radius_m + phase_rad)
