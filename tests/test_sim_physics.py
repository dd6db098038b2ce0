"""Physics of the simulator against closed forms and DESIGN.md section 3.

Each mechanism is checked through its building block (road, tire, vehicle, brakes,
sensor) and, where it is a speed or surface cue, in a simulated recording.
Tolerances are named next to their reasons.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import signal

from brakedist.sim import (
    ProtocolConfig,
    SimParams,
    brakes,
    powertrain,
    road,
    sensor,
    tire,
    vehicle,
)
from brakedist.sim.params import REAL_LOW_ORDERS_N, load_params
from brakedist.sim.plan import SessionPlan
from brakedist.sim.profiles import profile_path
from brakedist.sim.protocol import log_uniform, make_vehicle, simulate_session
from brakedist.units import FT, MPH, G

# The mechanisms one by one on the bright profile: every car with the tyre's own tones (the
# cabin family off), so a tone's size is the mechanism's, not a car's draw.
PARAMS = load_params(profile_path("bright"))
CFG = ProtocolConfig()  # 25 kHz, seed 0
CAR = make_vehicle(CFG, PARAMS)
FS = CFG.sample_rate
CIRC = 2 * np.pi * PARAMS.tire.rolling_radius_m
PITCH_SLOPE = PARAMS.tire.pitches / CIRC  # 33.0 Hz per m/s
TINING_M = PARAMS.surface("concrete").tining_spacing_m  # 12.7 mm


def _session(surface: str, v: float, params: SimParams = PARAMS, cfg: ProtocolConfig = CFG):
    plan = SessionPlan(0, "x.csv", surface, 20.0)
    return simulate_session(plan, cfg, params, CAR, exact_speed_mps=v)


def _valid_psd(s, nperseg: int = 8192):
    x = s.signal_g[s.valid_start : s.valid_stop].astype(float).sum(axis=1)
    return signal.welch(x, fs=FS, nperseg=nperseg)


# ---- road -----------------------------------------------------------------------------


def test_road_psd_slope_and_level():
    rng = np.random.default_rng(1)
    dx, gd = 0.01, 16e-6
    z = road.synth_profile(rng, 2**18, dx, gd)  # 2.6 km, band 0.02-10 cycle/m
    n, p = signal.welch(z, fs=1 / dx, nperseg=2**14)
    band = (n >= 0.05) & (n <= 5.0)  # inside the synthesized band, clear of its edges
    slope = np.polyfit(np.log10(n[band]), np.log10(p[band]), 1)[0]
    assert abs(slope + 2.0) < 0.15, slope
    near = (n > 0.08) & (n < 0.125)
    level = np.exp(np.mean(np.log(p[near] * (n[near] / road.N0) ** 2)))
    assert gd / 1.5 < level < gd * 1.5, level  # ISO 8608 class A centre at n0
    # Outside the band there is nothing.
    assert p[n > 12].max() < 1e-6 * p[band].max()


def test_envelope_moving_average():
    dx, length = 1e-3, 0.12
    x = np.arange(20_000) * dx
    const = np.full(x.size, 3.5e-3)
    assert np.allclose(road.envelope_moving_average(const, dx, length), const, rtol=1e-12)
    wave = np.sin(2 * np.pi * x / length)  # one wavelength per contact patch
    out = road.envelope_moving_average(wave, dx, length)
    assert out.size == x.size
    assert np.abs(out[200:-200]).max() < 1e-9  # averaged over one period: nothing left
    long = np.sin(2 * np.pi * x / 10.0)  # 10 m waves pass (sinc(0.012) ~ 1)
    assert np.abs(road.envelope_moving_average(long, dx, length) - long)[200:-200].max() < 1e-3


def test_joint_positions_and_steps():
    rng = np.random.default_rng(2)
    pos = road.joint_positions(rng, 500.0, 4.3, 0.05)
    gaps = np.diff(pos)
    assert abs(gaps.mean() - 4.3) < 0.02 and 0.03 < gaps.std() < 0.07
    assert 0 <= pos[0] < 4.3 and pos[-1] > 500.0
    assert road.joint_positions(rng, 500.0, 0.0, 0.05).size == 0

    dx = 1e-3
    x = np.arange(5000) * dx
    at = np.array([1.0, 2.5, 4.0])
    fault = np.array([1e-3, -2e-3, 0.5e-3])
    z = road.joint_profile(x, at, fault, width_m=0.0, depth_m=0.0)
    steps = np.flatnonzero(np.diff(z)) + 1
    assert np.array_equal(steps, np.searchsorted(x, at))
    assert np.allclose(np.diff(z)[steps - 1], fault)
    # The saw cut is a dip of the given depth around each joint, nothing elsewhere.
    cut = road.joint_profile(x, at, np.zeros(3), width_m=3.2e-3, depth_m=1.5e-3)
    assert np.isclose(cut.min(), -1.5e-3) and np.count_nonzero(cut) == 3 * 2 * 2


def test_joint_impacts_at_slab_rate_and_wheelbase_delay():
    """Joint-only road through front and rear quarter cars at a constant speed."""
    fs, v = 5000.0, 9.0
    veh, tp = PARAMS.vehicle, PARAMS.tire
    rng = np.random.default_rng(3)
    dx = 1e-3
    grid = np.arange(int(60 / dx)) * dx
    at = road.joint_positions(rng, grid[-1], 4.3, 0.05)
    at = at[at > 4.0]  # start on a flat slab
    fault = np.where(np.arange(at.size) % 2 == 0, 1e-3, -1e-3)
    prof = road.envelope_moving_average(
        road.joint_profile(grid, at, fault, 3.2e-3, 1.5e-3), dx, tp.contact_length_m
    )
    t = np.arange(int(5.0 * fs)) / fs
    x = v * t
    hits = {}
    for name, offset in (("front", veh.wheelbase_m + 1.0), ("rear", 1.0)):
        zr = np.interp(x + offset, grid, prof)
        _, ft = vehicle.quarter_car_response(zr, np.zeros_like(zr), veh, fs)
        jerk = np.abs(np.diff(ft, prepend=0.0))
        peaks, _ = signal.find_peaks(jerk, height=0.3 * jerk.max(), distance=int(0.2 * fs))
        hits[name] = peaks / fs
        expect = (at - offset) / v
        expect = expect[(expect > 0) & (expect < t[-1])]
        # One impact per joint crossing, within the 13 ms the contact patch takes.
        assert hits[name].size == expect.size
        assert np.abs(hits[name] - expect).max() < 0.015
        assert abs(np.diff(hits[name]).mean() - 4.3 / v) < 0.01  # slab rate v / spacing
    # The rear wheel's hit on each joint follows the front's by wheelbase / v (0.317 s).
    n = min(hits["front"].size, hits["rear"].size)
    delay = hits["rear"][:n] - hits["front"][:n]
    assert np.allclose(delay, veh.wheelbase_m / v, atol=2 / fs)


def test_session_joints_follow_the_slab_length():
    s = _session("concrete", 9.0, cfg=dataclasses.replace(CFG, sample_rate=2000.0))
    gaps = np.diff(s.extras["joints_m"])
    assert abs(gaps.mean() - 4.3) < 0.03 and gaps.std() < 0.1
    assert (
        _session("asphalt", 9.0, cfg=dataclasses.replace(CFG, sample_rate=2000.0))
        .extras["joints_m"]
        .size
        == 0
    )


# ---- tones: tread pitch and tining ------------------------------------------------------

TREAD_SPEEDS = np.array([13.0, 16.0, 19.0, 22.0, 25.0]) * MPH


@pytest.fixture(scope="module")
def tread_spectra():
    """Welch PSDs of the valid span with and without the tread impacts (same seeds)."""
    off = dataclasses.replace(PARAMS, tire=dataclasses.replace(PARAMS.tire, pitch_force_n=0.0))
    on_psd, off_psd, sessions = [], [], []
    for v in TREAD_SPEEDS:
        s = _session("asphalt", v)
        f, p_on = _valid_psd(s)
        _, p_off = _valid_psd(_session("asphalt", v, params=off))
        on_psd.append(p_on)
        off_psd.append(p_off)
        sessions.append(s)
    return f, np.array(on_psd), np.array(off_psd), sessions


@pytest.mark.xfail(
    strict=True,
    reason="tyre-cavity mode (215 Hz, Q 10) and the 420 Hz panel mode pull the raw "
    "Welch peak; the tread comb is spread over orders ~60-75 by pitch sequencing",
)
def test_tread_tone_raw_welch_peak_tracks_speed(tread_spectra):
    """The lead's recipe: raw Welch peak in 150-450 Hz against v, slope 33 Hz per m/s."""
    f, on, _, _ = tread_spectra
    band = (f >= 150) & (f <= 450)
    peaks = f[band][np.argmax(on[:, band], axis=1)]
    slope = np.polyfit(TREAD_SPEEDS, peaks, 1)[0]
    r = np.corrcoef(TREAD_SPEEDS, peaks)[0, 1]
    assert abs(slope / PITCH_SLOPE - 1) < 0.10 and r > 0.98, (peaks, slope, r)


def test_tread_tone_tracks_speed(tread_spectra):
    """Power the tread adds, located in wheel orders, sits at pitches x wheel rate.

    The tread's excitation is periodic per wheel turn, so its spectrum is a comb at wheel
    orders whose envelope is centred near the pitch count (67); the power-weighted
    centroid of the added power over orders 30-110, times the wheel rate, is the tone.
    """
    f, on, off, _ = tread_spectra
    tones = []
    for v, p_on, p_off in zip(TREAD_SPEEDS, on, off, strict=True):
        order = f * CIRC / v
        sel = (order >= 30) & (order <= 110)
        added = np.clip(p_on - p_off, 0.0, None)[sel]
        # The tread is the dominant source in this band: it adds most of the power.
        assert added.sum() > 0.5 * p_on[sel].sum()
        tones.append(np.sum(f[sel] * added) / added.sum())
    tones = np.array(tones)
    # A tone fixed in wheel orders is proportional to v: fit through the origin
    # (a free intercept over 5.8-11.2 m/s would amplify the per-speed scatter).
    slope = np.sum(TREAD_SPEEDS * tones) / np.sum(TREAD_SPEEDS**2)
    r = np.corrcoef(TREAD_SPEEDS, tones)[0, 1]
    # 10 %: the pitch sequence (0.8/1.0/1.2) and the rising accelerance of the modal
    # path skew the comb's envelope upwards (measured: orders 67-74, slope +6.5 %).
    assert abs(slope / PITCH_SLOPE - 1) < 0.10, (np.round(tones, 1), slope)
    assert r > 0.99, (np.round(tones, 1), r)


@pytest.mark.parametrize("v", [7.0, 9.0, 11.0])
def test_tining_tone_on_concrete(v):
    f, p = _valid_psd(_session("concrete", v), nperseg=16384)  # 1.5 Hz bins
    band = (f >= 450) & (f <= 1000)
    peak = f[band][np.argmax(p[band])]
    # 2 %: tine jitter (0.5 mm) and the driver's 0.2 % speed wander broaden the line.
    assert abs(peak / (v / TINING_M) - 1) < 0.02, (peak, v / TINING_M)
    # The line stands out of its band (no tining on asphalt: no such line there).
    assert p[band].max() > 10 * np.median(p[band])


# ---- quarter car ------------------------------------------------------------------------


def test_quarter_car_modes_closed_form():
    p = PARAMS.vehicle
    ms, mu = p.sprung_mass_kg, p.unsprung_mass_kg
    ks, kt = p.suspension_stiffness_n_m, p.tire_stiffness_n_m
    # det(K - w^2 M) = 0: ms mu w^4 - (ks mu + (ks + kt) ms) w^2 + ks kt = 0.
    w2 = np.sort(np.roots([ms * mu, -(ks * mu + (ks + kt) * ms), ks * kt]).real)
    expect = np.sqrt(w2) / (2 * np.pi)
    body, hop = vehicle.quarter_car_modes(p)
    assert np.allclose((body, hop), expect, rtol=1e-9)
    assert 1.0 < body < 1.2 and 10.5 < hop < 11.8  # DESIGN: ~1.1 Hz and ~11 Hz


@pytest.mark.parametrize("f0", [1.0, 5.0, 11.0])
def test_quarter_car_matches_continuous_transfer(f0):
    p, fs = PARAMS.vehicle, 2000.0
    a, b, c, d = vehicle.quarter_car_matrices(p)
    num, den = signal.ss2tf(a, b, c, d, input=0)  # road height input
    t = np.arange(int(15.0 * fs)) / fs
    zr = 1e-3 * np.sin(2 * np.pi * f0 * t)
    outs = vehicle.quarter_car_response(zr, np.zeros_like(zr), p, fs)
    tail = t > 9.0  # body mode decays with tau ~0.6 s; 9 s is ~15 tau
    basis = np.stack([np.sin(2 * np.pi * f0 * t[tail]), np.cos(2 * np.pi * f0 * t[tail])], 1)
    for out in (0, 1):
        _, h = signal.freqs(num[out], den, worN=[2 * np.pi * f0])
        coef, *_ = np.linalg.lstsq(basis, outs[out][tail], rcond=None)
        amp = np.hypot(*coef) / 1e-3
        # 3 %: bilinear warping at f0/fs <= 0.0055 is ~1e-4; the rest is margin.
        assert abs(amp / abs(h[0]) - 1) < 0.03, (out, amp, abs(h[0]))


# ---- brakes -----------------------------------------------------------------------------


def test_constant_deceleration_gives_v2_over_2a():
    fs, v0, a = 1000.0, 11.0, 0.85 * G
    v, k, dist = brakes.integrate_stop(v0, np.full(5000, a), fs)
    assert abs(dist / (v0**2 / (2 * a)) - 1) < 0.01
    assert abs(k / fs - v0 / a) < 2 / fs and v[k:].max() == 0.0
    assert np.isclose(brakes.closed_form_distance(v0, 0.0, 0.0, a), v0**2 / (2 * a))
    with pytest.raises(ValueError):
        brakes.integrate_stop(v0, np.full(10, a), fs)


@pytest.mark.parametrize(("v0", "rise"), [(11.0, 0.3), (8.9, 0.15), (1.0, 0.35)])
def test_lag_and_rise_match_closed_form(v0, rise):
    """(1.0 m/s, 0.35 s) stops inside the rise: the closed form's other branch."""
    fs = 25_000.0
    trial = brakes.BrakeTrial(0.1, rise, 0.8, 5.0, 0.0, 0.0, 0.0)
    t = np.arange(int(6 * fs)) / fs
    _, _, dist = brakes.integrate_stop(v0, brakes.decel_profile(t, trial), fs)
    closed = float(brakes.closed_form_distance(v0, 0.1, rise, 0.8 * G))
    assert abs(dist / closed - 1) < 1e-3, (dist, closed)


def test_expected_distance_is_monte_carlo_mean():
    rng = np.random.default_rng(5)
    p, mu_mean, v0 = PARAMS.brakes, 0.80, 20 * MPH
    trials = [brakes.draw_trial(rng, p, mu_mean) for _ in range(20_000)]
    mc = brakes.closed_form_distance(
        v0,
        np.array([t.lag_s for t in trials]),
        np.array([t.rise_s for t in trials]),
        np.array([t.mu for t in trials]) * G,
    )
    # 1 %: the Monte-Carlo standard error is ~0.05 % here.
    assert abs(brakes.expected_distance(v0, mu_mean, p) / mc.mean() - 1) < 0.01
    # Draws fall in their documented ranges.
    lag = np.array([t.lag_s for t in trials])
    assert lag.min() >= p.lag_s[0] and lag.max() <= p.lag_s[1]
    assert abs(np.std([t.mu for t in trials]) - p.mu_sigma) < 0.002


def test_read_marker_whole_feet():
    assert brakes.read_marker(10 * FT, 0.4) == 10.0
    assert brakes.read_marker(10 * FT, 0.6) == 11.0
    assert brakes.read_marker(0.01, -3.0) == 1.0
    labels = [
        brakes.read_marker(d, e)
        for d, e in zip(np.linspace(1, 12, 50), np.linspace(-1, 1, 50), strict=True)
    ]
    assert all(lab == int(lab) and lab >= 1 for lab in labels)


# ---- sensor -----------------------------------------------------------------------------


def test_recorded_axes_are_ac_coupled(tread_spectra):
    for s in tread_spectra[3]:
        x = s.signal_g[s.valid_start : s.valid_stop].astype(float)
        rms = x.std(axis=0)
        assert np.all(np.abs(x.mean(axis=0)) < 0.1 * rms), (x.mean(axis=0), rms)
        assert abs(x[:, 2].mean()) < 0.01  # no 1 g of gravity on z
        assert s.signal_g.dtype == np.float32


def test_ac_couple_starts_in_steady_state():
    x = np.tile([0.1, -0.2, 1.0], (2000, 1))
    y = sensor.ac_couple(x, PARAMS.sensor, FS)
    assert np.abs(y).max() < 1e-9
    # A step after the start does pass, then decays with tau = 1 / (2 pi 0.5 Hz).
    x[1000:, 2] += 0.5
    y = sensor.ac_couple(x, PARAMS.sensor, FS)
    assert 0.49 < y[1000, 2] < 0.51


def test_quantize_on_lsb_grid():
    p = PARAMS.sensor
    lsb = 1000.0 / 2**24
    x = np.random.default_rng(6).normal(0, 0.05, 10_000)
    q = sensor.quantize(x, p)
    assert np.allclose(q / lsb, np.round(q / lsb), atol=1e-6)
    assert np.abs(q - x).max() <= lsb / 2 + 1e-15
    assert sensor.quantize(np.array([900.0, -900.0]), p).tolist() == [500.0, -500.0]


def test_antialias_filter():
    n = 2**14
    imp = np.zeros((n, 3))
    imp[0] = 1.0
    h = np.abs(np.fft.rfft(sensor.antialias(imp, PARAMS.sensor, FS)[:, 0]))
    f = np.fft.rfftfreq(n, 1 / FS)
    db = 20 * np.log10(h + 1e-300)
    assert db[np.argmin(np.abs(f - 0.5 * FS))] < -40
    assert db[np.argmin(np.abs(f - 0.48 * FS))] < -40
    assert np.abs(db[f < 0.3 * FS]).max() < 0.1  # flat pass band


# ---- robustness mechanisms (off in the default car) -------------------------------------


@pytest.mark.parametrize("slope", [0.0, 2.0])
def test_macrotexture_spectrum_falls_as_n_to_the_minus_slope(slope):
    # 10-400 cycle/m, as the robustness row's laser-profile texture.
    dx = 1e-3
    z = road.macrotexture(np.random.default_rng(3), 2**18, dx, 0.25e-3, 1 / 400, 1 / 10, slope)
    assert z.std() == pytest.approx(0.25e-3, rel=1e-9)  # scaled to the rms exactly
    n, psd = signal.periodogram(z, fs=1 / dx)
    band = (n >= 12) & (n <= 380)
    fit = np.polyfit(np.log(n[band]), np.log(psd[band]), 1)[0]
    # Unit-modulus phases: every in-band bin carries exactly the designed power, so the
    # fitted exponent is exact up to the periodogram's leakage at the band edges.
    assert fit == pytest.approx(-slope, abs=0.05)
    assert psd[(n > 450) & (n < 500)].max() < 1e-6 * psd[band].max()  # nothing above the band


def test_aero_buffet_rms_grows_as_dynamic_pressure():
    p = dataclasses.replace(PARAMS.vehicle, aero_g_at_30mps=0.05)
    rms = {}
    for v in (10.0, 20.0, 30.0):
        acc = vehicle.aero_buffet(np.full(200_000, v), p, FS, np.random.default_rng(1))
        rms[v] = acc[5000:].std(axis=0) / G  # skip the filter's start
    # At 30 m/s the designed rms along the glass normal (0.5, 0, 0.866); 200k samples of a
    # 500 Hz-wide process: ~1 % sampling error.
    assert rms[30.0] == pytest.approx(0.05 * np.array(vehicle.AERO_AXES), rel=0.03, abs=1e-9)
    assert rms[10.0][2] / rms[30.0][2] == pytest.approx((10 / 30) ** 2, rel=0.03)
    assert rms[20.0][2] / rms[30.0][2] == pytest.approx((20 / 30) ** 2, rel=0.03)
    assert vehicle.aero_buffet(np.full(10, 9.0), PARAMS.vehicle, FS, None) is None  # off


def test_aero_buffet_in_a_session_adds_broadband_power_and_keeps_the_rest():
    on = dataclasses.replace(
        PARAMS, vehicle=dataclasses.replace(PARAMS.vehicle, aero_g_at_30mps=0.05)
    )
    a, b = _session("asphalt", 9.0), _session("asphalt", 9.0, params=on)
    assert a.label_ft == b.label_ft and a.valid_start == b.valid_start  # physics unchanged
    diff = (b.signal_g - a.signal_g)[a.valid_start : a.valid_stop].astype(float)
    # Expected z rms at 9 m/s: 0.05 g (9/30)^2 0.866 = 3.9 mg (the sensor's AC coupling and
    # anti-alias filter pass the 500 Hz band; quantisation adds well under 1 %).
    assert diff[:, 2].std() == pytest.approx(0.05 * 0.09 * 0.866, rel=0.1)
    assert diff[:, 1].std() < 1e-4  # nothing across the glass


# ---- tyre non-uniformity ------------------------------------------------------------------


def test_radial_force_variation_harmonics_closed_form():
    # One revolution sampled at 1024 points: the DFT's bin k is wheel order k, and a cosine
    # of amplitude A and phase phi there has the coefficient (A / 2) e^{i phi} exactly.
    n = 1024
    s = np.arange(n) / n * CIRC
    amps, phases = (12.0, 0.0, 5.0), np.array([0.3, 1.0, -2.0])  # orders 2, 3 (off), 4
    f = tire.radial_force_variation(s, CIRC, 40.0, amps, phases)
    c = np.fft.rfft(f) / n
    np.testing.assert_allclose(c[1], 20.0, atol=1e-9)  # the first harmonic, phase 0
    np.testing.assert_allclose(c[2], 6.0 * np.exp(0.3j), atol=1e-9)
    np.testing.assert_allclose(c[4], 2.5 * np.exp(-2.0j), atol=1e-9)
    others = np.delete(np.abs(c), [1, 2, 4])
    assert others.max() < 1e-9  # nothing at order 3 (amplitude 0) nor anywhere else
    # Without harmonics: the first-order line alone, as before they existed.
    np.testing.assert_array_equal(
        tire.radial_force_variation(s, CIRC, 40.0), 40.0 * np.cos(2 * np.pi * s / CIRC)
    )


def test_rfv_harmonics_phases_drawn_per_car_only_where_set():
    assert CAR.rfv_phases.size == 0  # the bright car draws none: its streams are unchanged
    p = dataclasses.replace(
        PARAMS, tire=dataclasses.replace(PARAMS.tire, rfv_harmonics_n=(9.0,) * 5)
    )
    car = make_vehicle(CFG, p)
    assert car.rfv_phases.shape == (5,)
    np.testing.assert_array_equal(car.pitch_seq, CAR.pitch_seq)  # same tyre otherwise
    np.testing.assert_array_equal(make_vehicle(CFG, p).rfv_phases, car.rfv_phases)  # per car


def test_rfv_harmonic_in_a_session_is_a_line_at_its_wheel_order():
    v = 9.0
    f0 = v / CIRC
    p = dataclasses.replace(
        PARAMS, tire=dataclasses.replace(PARAMS.tire, rfv_harmonics_n=(0.0, 0.0, 0.0, 0.0, 200.0))
    )  # order 6 only
    plan = SessionPlan(0, "x.csv", "asphalt", 20.0)
    a = _session("asphalt", v)
    b = simulate_session(plan, CFG, p, make_vehicle(CFG, p), exact_speed_mps=v)
    assert a.label_ft == b.label_ft  # the braking is untouched
    f, pa = _valid_psd(a, nperseg=1 << 14)
    _, pb = _valid_psd(b, nperseg=1 << 14)
    at = lambda hz: int(np.argmin(np.abs(f - hz)))  # noqa: E731
    assert pb[at(6 * f0)] > 10 * pa[at(6 * f0)]  # a line where order 6 sits
    np.testing.assert_allclose(pb[at(9 * f0)], pa[at(9 * f0)], rtol=0.05)  # and not at order 9


# ---- the cabin family -------------------------------------------------------------------


def test_imbalance_force_is_u_omega_squared_at_the_wheel_rate():
    r, u = 0.323, 6e-3
    s = np.linspace(0.0, 4 * 2 * np.pi * r, 4000, endpoint=False)  # four turns
    for v in (5.0, 10.0):
        f = tire.imbalance_force(s, np.full(s.shape, v), r, u)
        c = np.fft.rfft(f) / s.size * 2
        np.testing.assert_allclose(np.abs(c[4]), u * (v / r) ** 2, rtol=1e-9)  # order 1
        assert np.delete(np.abs(c), 4).max() < 1e-9 * np.abs(c[4])
    # doubling the speed quadruples it, unlike the radial force variation
    f1 = tire.imbalance_force(s, np.full(s.shape, 5.0), r, u)
    np.testing.assert_allclose(tire.imbalance_force(s, np.full(s.shape, 10.0), r, u), 4 * f1)


def test_log_uniform_draws_fill_their_range_evenly_in_log():
    rng = np.random.default_rng(1)
    x = np.array([log_uniform(rng, (0.017, 1.0)) for _ in range(4000)])
    assert x.min() >= 0.017 and x.max() <= 1.0
    # uniform in log: the median is the geometric middle, a quarter below the first quartile's
    np.testing.assert_allclose(np.median(np.log(x)), 0.5 * np.log(0.017), atol=0.06)
    np.testing.assert_allclose(np.mean(x < 0.017**0.75), 0.25, atol=0.03)
    assert log_uniform(rng, (0.0, 0.0)) == 0.0 and log_uniform(rng, (1.0, 1.0)) == 1.0


def test_each_car_seed_draws_its_cabin_once_and_the_sessions_share_it():
    p = SimParams()
    cars = [make_vehicle(ProtocolConfig(seed=7, car_seed=c), p) for c in range(40)]
    f = np.array([c.tread_factor for c in cars])
    assert 0.017 <= f.min() and f.max() <= 1.0 and np.unique(f).size == f.size  # a cabin each
    again = make_vehicle(ProtocolConfig(seed=123, car_seed=5), p)  # other sessions, car 5
    assert again.tread_factor == cars[5].tread_factor
    assert again.rfv_harmonics_n == cars[5].rfv_harmonics_n
    assert again.imbalance_kg_m == cars[5].imbalance_kg_m
    # the low orders are the real cars' shape times the car's factor, within 0.5-2
    h = np.array(cars[5].rfv_harmonics_n) / np.array(REAL_LOW_ORDERS_N)
    assert 0.5 <= h[0] <= 2.0 and np.allclose(h, h[0])
    u = np.array([c.imbalance_kg_m for c in cars])
    assert 1e-3 <= u.min() and u.max() <= 1.2e-2
    # the other per-car draws keep their streams: the same tyre with the family off
    bright = make_vehicle(ProtocolConfig(seed=7, car_seed=5), PARAMS)
    np.testing.assert_array_equal(bright.pitch_seq, cars[5].pitch_seq)
    assert bright.tread_wear_m == cars[5].tread_wear_m


def test_the_cabin_draws_scale_the_tones_in_a_session():
    """The family's car is the bright car with its tread comb times its factor: at the
    tread-pitch fundamental the line's power falls by the factor squared."""
    v = 9.0
    plan = SessionPlan(0, "x.csv", "concrete", 20.0)
    quiet = dataclasses.replace(CAR, tread_factor=0.1)
    a = simulate_session(plan, CFG, PARAMS, CAR, exact_speed_mps=v)
    b = simulate_session(plan, CFG, PARAMS, quiet, exact_speed_mps=v)
    f, pa = _valid_psd(a, nperseg=1 << 14)
    _, pb = _valid_psd(b, nperseg=1 << 14)
    k = int(np.argmin(np.abs(f - PARAMS.tire.pitches * v / CIRC)))
    ratio = pb[k - 2 : k + 3].max() / pa[k - 2 : k + 3].max()
    assert 0.003 < ratio < 0.05  # 0.01 for the comb alone; the background under it adds
    assert a.label_ft == b.label_ft  # the braking is untouched


def test_an_imbalanced_wheel_adds_a_first_order_line_growing_as_v_squared():
    plan = SessionPlan(0, "x.csv", "asphalt", 20.0)
    p = dataclasses.replace(PARAMS, tire=dataclasses.replace(PARAMS.tire, rfv_n=0.0))
    # 0.2 kg m, ten times the family's worst: at 15-25 mph the road's own heave at 2-5 Hz
    # hides the family's imbalances (the v^2 law: they show at motorway speeds)
    car = dataclasses.replace(CAR, imbalance_kg_m=0.2)
    gain = []
    for v in (9.0, 18.0):
        a = simulate_session(plan, CFG, p, CAR, exact_speed_mps=v)
        b = simulate_session(plan, CFG, p, car, exact_speed_mps=v)
        f, pa = _valid_psd(a, nperseg=1 << 15)
        _, pb = _valid_psd(b, nperseg=1 << 15)
        k = int(np.argmin(np.abs(f - v / CIRC)))
        gain.append(pb[k - 1 : k + 2].max() / pa[k - 1 : k + 2].max())
        assert gain[-1] > 2  # a line where the wheel rate sits
    assert gain[1] > gain[0]  # and it grows with the speed
    assert a.label_ft == b.label_ft  # the braking is untouched


@pytest.mark.parametrize(
    "pair", ["[0.0, 1.0]", "[-1.0, 1.0]", "[2.0, 1.0]"], ids=["zero low", "negative", "reversed"]
)
def test_a_cabin_range_that_is_no_log_uniform_range_is_one_clear_error(tmp_path, pair):
    from brakedist.errors import InputError

    f = tmp_path / "p.toml"
    f.write_text(f"[cabin]\ntread_factor = {pair}\n")
    with pytest.raises(InputError, match="tread_factor"):
        load_params(f)


def test_gears_for_speeds_follow_the_shift_schedule_at_each_speed():
    """The vectorised schedule is the scalar one at every speed, shift points included
    (a speed exactly on a shift point is in the higher gear)."""
    shifts = np.array([9.0, 16.0, 24.0, 33.0, 43.0])
    mph = np.array([0.0, 5.0, 8.999, 9.0, 15.0, 16.0, 23.5, 24.0, 30.0, 33.0, 42.9, 43.0, 70.0])
    got = powertrain.gears_for_speeds(mph * MPH, shifts)
    assert got.tolist() == [powertrain.gear_for_speed(v, shifts) for v in mph * MPH]
    assert got.tolist() == [1, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6]
