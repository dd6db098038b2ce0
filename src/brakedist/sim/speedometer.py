"""A CAN wheel-based vehicle speed, as a test car's bus carries it (``simulate --speed-channel``).

The brake ECU counts the ABS wheel-speed sensors' teeth and turns the wheels' rotation
rate ``omega = v_true / r_actual`` into a speed with the rolling radius it is configured
with, so the channel reads

    v_can = v_true * r_ecu / r_actual,    r_ecu = r_tyre + wear,    r_actual = r_tyre (1 + e)

where ``r_tyre`` is the simulated tyre's rolling radius (``TireParams.rolling_radius_m``,
the radius every other mechanism rolls on), ``wear`` the tread worn off since new, drawn
once per car (the ECU is set for the tyre new), and ``e`` the session's change of the
dynamic rolling radius (pressure, temperature, load). Each frame carries the speed at its
own time, rounded to the signal's resolution (SAE J1939 SPN 84: 1/256 km/h per bit), one
every ``message_period_s`` from a phase drawn per session. As ``brakedist import`` does
for a real recording (:mod:`brakedist.data.speed_channel`), the frames are interpolated onto the
accelerometer's sample times of the valid span and their median is the session's
``measured_speed_mph``.

Only the speed trajectory before the brake light goes in (the driver's wander included),
with the errors above and their own random draws: never the label, the trial or anything
after the brake. Every parameter is in :class:`~brakedist.sim.params.SpeedometerParams`
with its source.
"""

from __future__ import annotations

import numpy as np

from brakedist.data.speed_channel import speed_on_clock
from brakedist.errors import InputError
from brakedist.sim.params import SpeedometerParams
from brakedist.units import MPH


def check_params(p: SpeedometerParams) -> None:
    """Raise InputError for speedometer parameters that describe no channel.

    Args:
        p: the parameters (``[speedometer]`` in a ``--params`` file).
    """
    lo, hi = p.tread_wear_m
    if not 0 <= lo <= hi:
        raise InputError(f"[speedometer] tread_wear_m needs 0 <= low <= high, got {lo}, {hi}")
    if p.session_radius_sigma < 0:
        raise InputError("[speedometer] session_radius_sigma must not be negative")
    if p.resolution_mps < 0:
        raise InputError("[speedometer] resolution_mps must not be negative (0: none)")
    if not p.message_period_s > 0:
        raise InputError("[speedometer] message_period_s must be positive")


def car_tread_wear(rng: np.random.Generator, p: SpeedometerParams) -> float:
    """The tread worn off the car's tyres since new, m (uniform over ``tread_wear_m``).

    Args:
        rng: the car's own speedometer stream (``[car_seed, 4]``).
        p: the parameters.
    """
    return float(rng.uniform(*p.tread_wear_m))


def radius_ratio(tyre_radius_m: float, tread_wear_m: float, radius_change: float) -> float:
    """``r_ecu / r_actual``: the factor by which the channel over-reads the true speed.

    Args:
        tyre_radius_m: the simulated tyre's rolling radius, m.
        tread_wear_m: tread worn off since new (the ECU is set for the tyre new), m.
        radius_change: this session's relative change of the dynamic rolling radius, -.
    """
    return (tyre_radius_m + tread_wear_m) / (tyre_radius_m * (1.0 + radius_change))


def can_frames(
    v_mps: np.ndarray,
    fs: float,
    ratio: float,
    p: SpeedometerParams,
    phase_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The channel's frames over a speed trajectory: times (s) and speeds (m/s).

    Frames fall at ``phase_s + j * message_period_s`` within the trajectory's time span;
    each carries ``ratio * v`` at its time (linear between samples), rounded to
    ``resolution_mps`` (none where it is 0).

    Args:
        v_mps: true speed at the samples ``k / fs``, m/s, shape (n,) (up to the brake).
        fs: sample rate, Hz.
        ratio: :func:`radius_ratio`.
        p: the parameters.
        phase_s: time of the first frame, s (in ``[0, message_period_s)``).
    """
    t_end = (v_mps.size - 1) / fs
    n_frames = max(0, int(np.floor((t_end - phase_s) / p.message_period_s)) + 1)
    t = phase_s + p.message_period_s * np.arange(n_frames)
    v = ratio * np.interp(t, np.arange(v_mps.size) / fs, v_mps)
    if p.resolution_mps > 0:
        v = np.round(v / p.resolution_mps) * p.resolution_mps
    return t, v


def measured_speed_mph(
    t_can: np.ndarray, v_can: np.ndarray, fs: float, start: int, stop: int
) -> float:
    """The frames' median over the valid span, mph, as ``brakedist import`` takes it.

    The frames are put on the accelerometer's sample times ``k / fs`` of ``[start, stop)``
    with :func:`brakedist.data.speed_channel.speed_on_clock` (linear, NaN outside the frames' span).

    Args:
        t_can: frame times, s.
        v_can: frame speeds, m/s.
        fs: the accelerometer's sample rate, Hz.
        start: first sample of the valid span.
        stop: one past its last sample.

    Raises:
        InputError: no frame covers the valid span (a message period longer than it).
    """
    if t_can.size < 2:
        raise InputError("[speedometer] message_period_s leaves fewer than two frames")
    span = speed_on_clock(t_can, v_can, np.arange(start, stop) / fs)
    if np.isnan(span).all():
        raise InputError("[speedometer] no frame covers the valid span (message_period_s)")
    return float(np.nanmedian(span)) / MPH


def session_speed(
    v_pre_mps: np.ndarray,
    fs: float,
    start: int,
    stop: int,
    tyre_radius_m: float,
    tread_wear_m: float,
    p: SpeedometerParams,
    rng: np.random.Generator,
) -> tuple[float, float]:
    """One session's ``measured_speed_mph`` and the ratio it was read with.

    Args:
        v_pre_mps: true speed from the first sample up to the brake light, m/s, shape (n,).
        fs: sample rate, Hz.
        start: first sample of the valid span.
        stop: one past its last sample (``stop <= n``).
        tyre_radius_m: the simulated tyre's rolling radius, m.
        tread_wear_m: the car's tread wear (:func:`car_tread_wear`), m.
        p: the parameters.
        rng: the session's own speedometer stream (``[seed, 3, index, 3]``).

    Returns:
        (median over the valid span in mph, ``r_ecu / r_actual``).
    """
    # Draw order is fixed: radius change, then the frames' phase.
    change = p.session_radius_sigma * rng.standard_normal()
    phase = rng.uniform(0.0, p.message_period_s)
    ratio = radius_ratio(tyre_radius_m, tread_wear_m, change)
    t, v = can_frames(v_pre_mps, fs, ratio, p, phase)
    return measured_speed_mph(t, v, fs, start, stop), ratio
