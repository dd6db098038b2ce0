"""Vehicle dynamics as causal digital filters, all SI (m, s, N, m/s^2).

Continuous models are discretised with the bilinear transform and applied with
``sosfilt`` over the whole session, state carried from the first sample, so a sample
depends only on the inputs before it.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import signal

from brakedist.sim.params import Mode, VehicleParams
from brakedist.units import G


def quarter_car_matrices(p: VehicleParams) -> tuple[np.ndarray, ...]:
    """State space of the 2-DOF quarter car.

    State ``[zs, zs', zu, zu']``; inputs ``[zr (road height, m), Fw (force at the wheel, N)]``;
    outputs ``[zs'' (body acceleration, m/s^2), Ft (dynamic tyre contact force, N)]`` with

        ms zs'' = -ks (zs - zu) - cs (zs' - zu')
        mu zu'' =  ks (zs - zu) + cs (zs' - zu') + kt (zr - zu) + Fw
        Ft      =  kt (zr - zu) + Fw

    Args:
        p: vehicle parameters (per-corner masses and rates).
    """
    ms, mu = p.sprung_mass_kg, p.unsprung_mass_kg
    ks, cs, kt = p.suspension_stiffness_n_m, p.suspension_damping_n_s_m, p.tire_stiffness_n_m
    a = np.array(
        [
            [0, 1, 0, 0],
            [-ks / ms, -cs / ms, ks / ms, cs / ms],
            [0, 0, 0, 1],
            [ks / mu, cs / mu, -(ks + kt) / mu, -cs / mu],
        ],
        dtype=float,
    )
    b = np.array([[0, 0], [0, 0], [0, 0], [kt / mu, 1 / mu]], dtype=float)
    c = np.array([[-ks / ms, -cs / ms, ks / ms, cs / ms], [0, 0, -kt, 0]], dtype=float)
    d = np.array([[0, 0], [kt, 1]], dtype=float)
    return a, b, c, d


def quarter_car_modes(p: VehicleParams) -> tuple[float, float]:
    """Undamped body and wheel-hop frequencies, Hz (about 1.1 and 11 Hz by default)."""
    a, *_ = quarter_car_matrices(p)
    k = np.array([[a[1, 0], a[1, 2]], [a[3, 0], a[3, 2]]])
    w2 = np.sort(np.abs(np.linalg.eigvals(k)))
    return tuple(float(v) for v in np.sqrt(w2) / (2 * np.pi))  # type: ignore[return-value]


@functools.lru_cache(maxsize=64)
def _quarter_car_sos(p: VehicleParams, fs: float) -> dict[tuple[int, int], np.ndarray]:
    """Discrete second-order sections of each (output, input) path of the quarter car."""
    mats = quarter_car_matrices(p)
    return {(o, i): _ss_to_sos(*mats, o, i, fs) for o in (0, 1) for i in (0, 1)}


def _ss_to_sos(a, b, c, d, out: int, inp: int, fs: float) -> np.ndarray:
    num, den = signal.ss2tf(a, b, c, d, input=inp)
    row = num[out].copy()
    # ss2tf leaves round-off (~1e-16 relative) where the true coefficient is zero;
    # drop it so the zeros are not spurious far-away roots.
    row[np.abs(row) < 1e-9 * np.abs(row).max()] = 0.0
    z, pz, k = signal.tf2zpk(np.trim_zeros(row, "f"), den)
    zd, pd, kd = signal.bilinear_zpk(z, pz, k, fs)
    return signal.zpk2sos(zd, pd, kd)


def quarter_car_response(
    zr: np.ndarray, fw: np.ndarray, p: VehicleParams, fs: float
) -> tuple[np.ndarray, np.ndarray]:
    """Body acceleration and tyre force of one corner, causally, from rest at equilibrium.

    Args:
        zr: enveloped road height under the wheel, m, shape (n,).
        fw: force applied at the wheel (tread, texture, non-uniformity), N, shape (n,).
        p: vehicle parameters.
        fs: sample rate, Hz.

    Returns:
        (body acceleration m/s^2, dynamic contact force N), each shape (n,).
    """
    sos = _quarter_car_sos(p, float(fs))
    zr = zr - zr[0]  # start at static equilibrium on the local road height
    fw = fw - fw[0]
    outs = []
    for out in (0, 1):
        y = signal.sosfilt(sos[(out, 0)], zr)
        y += signal.sosfilt(sos[(out, 1)], fw)
        outs.append(y)
    return outs[0], outs[1]


def windshield_weights(p: VehicleParams) -> tuple[float, float]:
    """Rigid-body interpolation of front and rear body motion at the windshield mount.

    L: the half car is approximated by front and rear quarter cars joined by a rigid body,
    so heave at the mount is ``wf * front + wr * rear`` by lever arms.
    """
    wr = p.windshield_from_front_axle_m / p.wheelbase_m
    return 1.0 - wr, wr


def pitch_response(decel: np.ndarray, p: VehicleParams, fs: float) -> np.ndarray:
    """Body pitch (nose down positive, rad) driven by longitudinal deceleration, causal.

    Second-order dive: ``theta'' + 2 z w theta' + w^2 theta = w^2 K a``.

    Args:
        decel: deceleration, m/s^2 (positive when braking), shape (n,).
        p: vehicle parameters (gain K, pitch frequency and damping).
        fs: sample rate, Hz.
    """
    w = 2 * np.pi * p.pitch_freq_hz
    num = [w * w * p.pitch_per_decel_rad_s2_m]
    den = [1.0, 2 * p.pitch_zeta * w, w * w]
    z, pz, k = signal.tf2zpk(num, den)
    sos = signal.zpk2sos(*signal.bilinear_zpk(z, pz, k, fs))
    return signal.sosfilt(sos, decel)


def causal_second_derivative(x: np.ndarray, fs: float) -> np.ndarray:
    """Backward-difference second derivative (uses only present and past samples)."""
    d1 = np.diff(x, prepend=x[0]) * fs
    return np.diff(d1, prepend=d1[0]) * fs


def modal_path(force: np.ndarray, modes: tuple[Mode, ...], fs: float) -> np.ndarray:
    """Structure-borne path: tyre contact force (N) -> windshield acceleration (m/s^2), 3 axes.

    Sum of single-degree-of-freedom accelerances ``(s^2/m) / (s^2 + 2 z w s + w^2)``, each
    weighted by its participation along (x, y, z).

    Args:
        force: summed dynamic contact force, N, shape (n,).
        modes: the path's modes.
        fs: sample rate, Hz.

    Returns:
        Acceleration, m/s^2, shape (n, 3).
    """
    out = np.zeros((force.size, 3))
    for m in modes:
        w = 2 * np.pi * m.freq_hz
        z, pz, k = signal.tf2zpk([1.0 / m.mass_kg, 0.0, 0.0], [1.0, 2 * m.zeta * w, w * w])
        sos = signal.zpk2sos(*signal.bilinear_zpk(z, pz, k, fs))
        y = signal.sosfilt(sos, force)
        out += y[:, None] * np.asarray(m.axes)[None, :]
    return out


# Normal of a windshield raked 60 deg from vertical, along (x fore-aft, y lateral, z up):
# the glass is pushed along its normal by the wall pressure (L).
AERO_AXES = (0.5, 0.0, 0.866)


def aero_buffet(
    v: np.ndarray, p: VehicleParams, fs: float, rng: np.random.Generator
) -> np.ndarray | None:
    """Aerodynamic buffeting of the glass at the mount, m/s^2, shape (n, 3) (None when off).

    Turbulent wall pressure on the glass is broadband and its rms scales with the dynamic
    pressure rho v^2 / 2 [Bull 1996; Goody 2004]: a unit-rms white source shaped by a
    first-order low-pass at ``aero_corner_hz`` (L; measured wall-pressure spectra are flat
    then fall, the roll-off is the stated simplification), scaled sample by sample to
    ``aero_g_at_30mps * (v / 30 m/s) ** aero_speed_exp`` and projected on the glass normal.

    Args:
        v: vehicle speed, m/s, shape (n,).
        p: vehicle parameters (the ``aero_*`` fields).
        fs: sample rate, Hz.
        rng: the buffeting's own stream (the sensor-noise stream's child).
    """
    if p.aero_g_at_30mps <= 0:
        return None
    sos = signal.butter(1, p.aero_corner_hz, fs=fs, output="sos")
    impulse = signal.sosfilt(sos, np.r_[1.0, np.zeros(int(20 * fs / p.aero_corner_hz))])
    shaped = signal.sosfilt(sos, rng.standard_normal(v.size)) / np.sqrt(np.sum(impulse**2))
    level = p.aero_g_at_30mps * G * (np.abs(v) / 30.0) ** p.aero_speed_exp
    return (shaped * level)[:, None] * np.asarray(AERO_AXES)[None, :]
