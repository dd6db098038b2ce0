"""Engine speed and the engine orders it shakes the body with."""

from __future__ import annotations

import numpy as np

from brakedist.sim.params import PowertrainParams
from brakedist.units import MPH


def gear_for_speed(speed_mps: float, shift_points_mph: np.ndarray) -> int:
    """Gear (1-based) on a light-throttle upshift schedule.

    Args:
        speed_mps: vehicle speed, m/s.
        shift_points_mph: this trial's upshift speeds 1-2, 2-3, ..., mph (ascending).
    """
    return 1 + int(np.sum(speed_mps / MPH >= np.asarray(shift_points_mph)))


def gears_for_speeds(speeds_mps: np.ndarray, shift_points_mph: np.ndarray) -> np.ndarray:
    """:func:`gear_for_speed` at each of ``speeds_mps`` (shape (n,)), as integers, shape (n,)."""
    over = np.asarray(speeds_mps)[:, None] / MPH >= np.asarray(shift_points_mph)[None, :]
    return 1 + np.sum(over, axis=1)


def engine_rpm(
    speed_mps: np.ndarray,
    gear: np.ndarray,
    p: PowertrainParams,
    rolling_radius_m: float,
    slip: float,
    idle_rpm: float,
) -> np.ndarray:
    """Engine speed, rpm: wheel speed through gear and final drive, plus converter slip.

    Args:
        speed_mps: vehicle speed, m/s, shape (n,).
        gear: gear (1-based) per sample, shape (n,).
        p: powertrain parameters.
        rolling_radius_m: tyre rolling radius, m.
        slip: torque-converter slip in gears 1-3 (the converter locks from 4th), -.
        idle_rpm: idle speed, rpm (the engine never turns slower).
    """
    ratios = np.asarray(p.gear_ratios)[np.asarray(gear) - 1]
    slip_g = np.where(np.asarray(gear) <= 3, slip, 0.0)
    wheel_rpm = np.asarray(speed_mps) / (2 * np.pi * rolling_radius_m) * 60.0
    return np.maximum(wheel_rpm * ratios * p.final_drive * (1 + slip_g), idle_rpm)


def firing_hz(rpm: np.ndarray) -> np.ndarray:
    """Second engine order of an inline four (two firings per revolution), Hz = rpm/30."""
    return np.asarray(rpm) / 30.0


def engine_vibration(
    rpm: np.ndarray, p: PowertrainParams, fs: float, phases: np.ndarray
) -> np.ndarray:
    """Engine orders at the windshield, g, shape (n, 3).

    Second-order shaking of an inline four grows with rpm^2 (inertial force); the 4th and
    the residual 1st order ride along at fixed ratios (L).

    Args:
        rpm: engine speed per sample, rpm.
        p: powertrain parameters.
        fs: sample rate, Hz.
        phases: three start phases (orders 2, 4, 1), rad.
    """
    f2 = firing_hz(rpm)
    phi2 = 2 * np.pi * np.cumsum(f2) / fs + phases[0]
    amp = p.order2_g * (np.asarray(rpm) / 1500.0) ** 2
    wave = (
        np.sin(phi2)
        + p.order4_ratio * np.sin(2 * phi2 + phases[1])
        + p.order1_ratio * np.sin(0.5 * phi2 + phases[2])
    )
    return (amp * wave)[:, None] * np.asarray(p.order2_axes)[None, :]
