"""The emergency stop: brake light on -> deceleration -> standstill, and its distance.

Time is measured from the brake light. The trial's randomness (lag, rise, friction,
ABS) is drawn from a stream of its own that never touches the signal before the brake.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from brakedist.sim.params import BrakeParams
from brakedist.units import FT, G

MU_RANGE = (0.3, 1.2)  # friction utilisation of any one stop is clipped to this range


@dataclass(frozen=True)
class BrakeTrial:
    """One stop's random draws.

    Args:
        lag_s: brake light -> deceleration onset, s.
        rise_s: linear rise time to full deceleration, s.
        mu: friction utilisation of this stop, -.
        abs_hz: ABS modulation frequency, Hz.
        abs_depth: relative ripple of the deceleration, -.
        abs_phase: ripple phase, rad.
        reading_error_ft: the observer's reading error before rounding to a marker, ft.
    """

    lag_s: float
    rise_s: float
    mu: float
    abs_hz: float
    abs_depth: float
    abs_phase: float
    reading_error_ft: float


def draw_trial(rng: np.random.Generator, p: BrakeParams, mu_mean: float) -> BrakeTrial:
    """Draw one stop's randomness.

    Args:
        rng: the trial's own random stream.
        p: brake parameters.
        mu_mean: mean friction utilisation of the surface.
    """
    return BrakeTrial(
        lag_s=float(rng.uniform(*p.lag_s)),
        rise_s=float(rng.uniform(*p.rise_s)),
        mu=float(np.clip(mu_mean + p.mu_sigma * rng.standard_normal(), *MU_RANGE)),
        abs_hz=float(rng.uniform(*p.abs_hz)),
        abs_depth=float(rng.uniform(*p.abs_depth)),
        abs_phase=float(rng.uniform(0, 2 * np.pi)),
        reading_error_ft=float(p.reading_sigma_ft * rng.standard_normal()),
    )


def decel_profile(t: np.ndarray, trial: BrakeTrial) -> np.ndarray:
    """Commanded deceleration (m/s^2, positive) at times t after the brake light.

    Zero before the lag, a linear rise, then ``mu g`` with ABS ripple.

    Args:
        t: time since brake light, s.
        trial: the stop's draws.
    """
    a_full = trial.mu * G
    ramp = np.clip((t - trial.lag_s) / max(trial.rise_s, 1e-9), 0.0, 1.0)
    t_on = t - trial.lag_s - trial.rise_s
    ripple = np.where(
        t_on > 0, trial.abs_depth * np.sin(2 * np.pi * trial.abs_hz * t_on + trial.abs_phase), 0.0
    )
    return a_full * ramp * (1.0 + ripple)


def integrate_stop(v0: float, decel: np.ndarray, fs: float) -> tuple[np.ndarray, int, float]:
    """Speed under a deceleration history, until standstill.

    Args:
        v0: speed at the brake light, m/s.
        decel: deceleration per sample from the brake light on, m/s^2.
        fs: sample rate, Hz.

    Returns:
        (speed per sample m/s, index of standstill, distance brake light -> standstill m).
        Trapezoidal integration; speed is clamped at zero.
    """
    dt = 1.0 / fs
    dv = np.concatenate([[0.0], 0.5 * (decel[1:] + decel[:-1]) * dt])
    v = v0 - np.cumsum(dv)
    stopped = np.flatnonzero(v <= 0.0)
    if stopped.size == 0:
        raise ValueError("deceleration history too short to stop the vehicle")
    k = int(stopped[0])
    # Exact crossing between samples k-1 and k, for the distance.
    frac = v[k - 1] / (v[k - 1] - v[k]) if k > 0 else 0.0
    v[k:] = 0.0
    dist = float(np.sum(0.5 * (v[1:k] + v[: k - 1])) * dt + 0.5 * v[k - 1] * frac * dt)
    return v, k, dist


def closed_form_distance(
    v0: np.ndarray | float, lag_s, rise_s, decel: np.ndarray | float
) -> np.ndarray:
    """Stopping distance with a lag, a linear rise and then constant deceleration, m.

    ``d = v0 lag + (v0 r - a r^2 / 6) + (v0 - a r / 2)^2 / (2 a)`` when the car is still
    moving at the end of the rise, else the stop inside the rise,
    ``v0 lag + (2/3) v0 sqrt(2 v0 r / a)``. With lag = rise = 0 this is ``v0^2 / (2 a)``.

    Args:
        v0: speed at the brake light, m/s.
        lag_s: lag, s.
        rise_s: rise time, s.
        decel: full deceleration, m/s^2.
    """
    v0, lag, r, a = np.broadcast_arrays(
        *(np.asarray(x, dtype=float) for x in (v0, lag_s, rise_s, decel))
    )
    v_end = v0 - a * r / 2
    full = v0 * lag + v0 * r - a * r * r / 6 + np.maximum(v_end, 0) ** 2 / (2 * a)
    # Stop during the rise: v(t) = v0 - a t^2 / (2 r) -> t_s = sqrt(2 v0 r / a).
    t_s = np.sqrt(2 * v0 * np.maximum(r, 1e-12) / a)
    inside = v0 * lag + v0 * t_s - a * t_s**3 / (6 * np.maximum(r, 1e-12))
    return np.where(v_end > 0, full, inside)


def expected_distance(v0: float, mu_mean: float, p: BrakeParams, nodes: int = 9) -> float:
    """Expected stopping distance at an exact speed on a surface, m (the oracle).

    Averages the closed form over the trial randomness by quadrature: uniform lag and rise
    (Gauss-Legendre) and Gaussian friction (Gauss-Hermite). The ABS ripple's mean effect
    and the reading error are zero-mean to first order and left out.

    Args:
        v0: exact speed at the brake light, m/s.
        mu_mean: the surface's mean friction utilisation, -.
        p: brake parameters.
        nodes: quadrature nodes per dimension.
    """
    xl, wl = np.polynomial.legendre.leggauss(nodes)
    xh, wh = np.polynomial.hermite_e.hermegauss(nodes)
    wh = wh / wh.sum()
    wl = wl / wl.sum()
    lag = p.lag_s[0] + (xl + 1) / 2 * (p.lag_s[1] - p.lag_s[0])
    rise = p.rise_s[0] + (xl + 1) / 2 * (p.rise_s[1] - p.rise_s[0])
    mu = np.clip(mu_mean + p.mu_sigma * xh, *MU_RANGE)
    lg, rg, mg = np.meshgrid(lag, rise, mu, indexing="ij")
    w = wl[:, None, None] * wl[None, :, None] * wh[None, None, :]
    return float(np.sum(w * closed_form_distance(v0, lg, rg, mg * G)))


def read_marker(true_distance_m: float, reading_error_ft: float) -> float:
    """The label: the distance read off 1 ft floor markers (nearest marker), ft (>= 1).

    Args:
        true_distance_m: integrated distance brake light -> standstill, m.
        reading_error_ft: the observer's error before rounding, ft.
    """
    return float(max(1.0, np.round(true_distance_m / FT + reading_error_ft)))
