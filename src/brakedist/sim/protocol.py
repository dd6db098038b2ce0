"""The paper's protocol, simulated: which sessions, and one session from physics.

A session is built in this order (each step a mechanism of its own module):

1. the trial plan: surface, nominal speed, the exact speed (uniform within the tolerance),
   the session length, the moment of the brake light, the valid span;
2. the speed history: constant (with a slow driver wander) up to the brake light, then
   the stop (:mod:`brakes`) and standstill;
3. the road under each wheel (:mod:`road`), sampled at the wheel's position, and the
   tyre's excitation (:mod:`tire`), a function of the wheel's rolled distance;
4. four quarter cars, the rigid-body windshield interpolation, the structure-borne
   modal path, body pitch under braking (:mod:`vehicle`) and the engine (:mod:`powertrain`);
5. the sensor chain (:mod:`sensor`);
6. with ``speed_channel``, the CAN wheel-based vehicle speed over the valid span
   (:mod:`speedometer`), from the speed history before the brake light only.

Three independent random streams per session: ``conditions`` (everything the car
and road do before the brake), ``trial`` (the stop's lag, rise, friction, ABS and the
reading of the marker) and ``noise`` (the sensor). The brake light's time is planned
from the conditions alone, so the trial stream cannot move or change anything before
the brake; a test regenerates a session with another trial stream and checks that every
sample before the brake light is bit-identical. The speed channel draws from streams of
its own (``[seed, 3, index, 3]`` per session, ``[car_seed, 4]`` per car), so switching it
on changes no other byte.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from brakedist.errors import InputError
from brakedist.sim import brakes, powertrain, road, sensor, speedometer, tire, vehicle
from brakedist.sim.params import REAL_LOW_ORDERS_N, SimParams, SurfaceParams
from brakedist.sim.plan import ProtocolConfig, SessionPlan
from brakedist.units import FT, MPH, G


@dataclass
class SimSession:
    """One simulated session: the recorded signal and its hidden truth."""

    plan: SessionPlan
    signal_g: np.ndarray  # (n, 3) float32, recorded ax, ay, az in g
    valid_start: int
    valid_stop: int
    brake_index: int  # sample of the brake light
    stop_index: int  # sample of standstill
    speed_mps: float  # exact speed at the brake light
    mu: float
    true_distance_ft: float
    expected_distance_ft: float
    label_ft: float
    extras: dict = field(default_factory=dict)
    measured_speed_mph: float | None = None  # the CAN speed's valid-span median (if recorded)


@dataclass(frozen=True)
class Vehicle:
    """What stays the same across sessions: the car's tyre design, its tread wear and how
    bright its cabin carries the tyre's tones (the cabin family's draws, ``CabinParams``)."""

    pitch_seq: np.ndarray
    tread_wear_m: float = 0.0  # worn off since new; read only by the speed channel
    # Phases of the radial force variation's higher harmonics (``rfv_harmonics_n``), rad.
    rfv_phases: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # The cabin family's draws: factor on the tread gain; the harmonics' amplitudes, N (the
    # tyre's own plus the family's low orders); the wheels' residual imbalance, kg m, and
    # where on each wheel (FL, FR, RL, RR) it sits, rad.
    tread_factor: float = 1.0
    rfv_harmonics_n: tuple[float, ...] = ()
    imbalance_kg_m: float = 0.0
    imbalance_phases: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)


def log_uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    """One draw, uniform in log between the range's ends (either end itself where they are
    equal, 0 included); the generator advances one draw either way."""
    lo, hi = lo_hi
    u = rng.uniform()
    if lo == hi:
        return float(lo)
    return float(lo * (hi / lo) ** u)


def _cabin_draws(car_seed: int, params: SimParams) -> dict:
    """The car's cabin, from a stream of its own (``[car_seed, 6]``): :class:`Vehicle`'s
    ``tread_factor``, ``rfv_harmonics_n`` (N), ``imbalance_kg_m`` and ``imbalance_phases``."""
    cab = params.cabin
    rng = np.random.default_rng(np.random.SeedSequence([car_seed, 6]))
    tread = log_uniform(rng, cab.tread_factor)
    low = log_uniform(rng, cab.low_order_factor)
    imbalance = log_uniform(rng, cab.imbalance_kg_m)
    own = params.tire.rfv_harmonics_n
    family = tuple(low * a for a in REAL_LOW_ORDERS_N) if low else ()
    n = max(len(own), len(family))
    pad = lambda t: tuple(t) + (0.0,) * (n - len(t))  # noqa: E731
    harm = tuple(float(a + b) for a, b in zip(pad(own), pad(family), strict=True))
    phases = tuple(float(p) for p in rng.uniform(0.0, 2 * np.pi, 4))
    return {
        "tread_factor": tread,
        "rfv_harmonics_n": harm,
        "imbalance_kg_m": imbalance,
        "imbalance_phases": phases,
    }


def make_vehicle(cfg: ProtocolConfig, params: SimParams) -> Vehicle:
    """The test car, drawn once per car from the car seed (default: the data set's seed).

    Args:
        cfg: the protocol (for ``car_seed``, else ``seed``).
        params: physics parameters.
    """
    car_seed = cfg.seed if cfg.car_seed is None else cfg.car_seed
    rng = np.random.default_rng(np.random.SeedSequence([car_seed, 2]))
    pitch_seq = tire.pitch_sequence(rng, params.tire.pitches, params.tire.pitch_ratios)
    # The tread wear from a stream of its own: the pitch sequence keeps its draws.
    wear_rng = np.random.default_rng(np.random.SeedSequence([car_seed, 4]))
    wear = speedometer.car_tread_wear(wear_rng, params.speedometer)
    cabin = _cabin_draws(car_seed, params)
    # The non-uniformity's phases from a stream of their own, drawn only where harmonics are
    # set: the other draws, and a car without them (the bright profile), are unchanged.
    phases = np.zeros(0)
    if cabin["rfv_harmonics_n"]:
        rfv_rng = np.random.default_rng(np.random.SeedSequence([car_seed, 5]))
        phases = rfv_rng.uniform(0.0, 2 * np.pi, len(cabin["rfv_harmonics_n"]))
    return Vehicle(pitch_seq, wear, phases, **cabin)


def session_seeds(cfg: ProtocolConfig, index: int) -> tuple[np.random.SeedSequence, ...]:
    """The (conditions, trial, noise) streams of session ``index``, independent of order.

    Args:
        cfg: the protocol (for the seed).
        index: session index, 0-based.
    """
    return tuple(np.random.SeedSequence([cfg.seed, 3, index, k]) for k in range(3))


def speedometer_seed(cfg: ProtocolConfig, index: int) -> np.random.SeedSequence:
    """Session ``index``'s speed-channel stream, apart from the three of :func:`session_seeds`.

    Args:
        cfg: the protocol (for the seed).
        index: session index, 0-based.
    """
    return np.random.SeedSequence([cfg.seed, 3, index, 3])


def draw_set_speed_mps(plan, cfg: ProtocolConfig, rc: np.random.Generator) -> float:
    """The session's exact set speed, m/s: its nominal speed plus a uniform draw within the
    protocol's tolerance. The first draw of the conditions stream (``session_seeds``' first),
    so it can be drawn without simulating anything else (``benchmarks/studies/check_scale_pin.py``).

    Args:
        plan: the schedule row.
        cfg: the protocol.
        rc: the session's conditions stream, before any other draw.
    """
    tol = cfg.speed_tolerance_mph
    return (plan.speed_mph + rc.uniform(-tol, tol)) * MPH


def _ou_wander(rng: np.random.Generator, n: int, fs: float, rms: float, tau_s: float = 2.0):
    """Slow zero-mean speed wander (Ornstein-Uhlenbeck at 100 Hz, interpolated), relative."""
    m = max(2, int(n / fs * 100) + 2)
    a = np.exp(-0.01 / tau_s)
    w = np.empty(m)
    w[0] = rms * rng.standard_normal()
    e = rms * np.sqrt(1 - a * a) * rng.standard_normal(m)
    for i in range(1, m):
        w[i] = a * w[i - 1] + e[i]
    return np.interp(np.arange(n) / fs, np.arange(m) / 100.0, w)


def _nominal_stop_s(v0: float, mu: float, params: SimParams) -> float:
    """Planned stop duration from the mean lag, rise and friction (no trial draws), s."""
    b = params.brakes
    lag, rise = np.mean(b.lag_s), np.mean(b.rise_s)
    return float(lag + rise / 2 + v0 / (mu * G))


@dataclass(frozen=True)
class _Timing:
    """Step 1, the plan's times: the set speed, when the brake light comes, the valid span."""

    v_set: float  # exact set speed, m/s
    duration: float  # session length, s
    t_brake: float  # the brake light, s
    k_brake: int  # the brake light, sample
    valid_start: int
    valid_stop: int


def _plan_timing(
    plan: SessionPlan,
    cfg: ProtocolConfig,
    params: SimParams,
    mu_mean: float,
    rc: np.random.Generator,
    exact_speed_mps: float | None,
) -> _Timing:
    """The plan, from the conditions stream only (its first draws, in this order)."""
    fs = cfg.sample_rate
    v_set = draw_set_speed_mps(plan, cfg, rc)
    if exact_speed_mps is not None:
        v_set = float(exact_speed_mps)
    duration = rc.uniform(*cfg.duration_s)
    standstill = rc.uniform(*cfg.standstill_s)
    t_brake = duration - standstill - _nominal_stop_s(v_set, mu_mean, params)
    margin = rc.uniform(*cfg.valid_margin_s)
    span = rc.uniform(*cfg.valid_span_s)
    span = min(span, t_brake - margin - 0.3)
    if span < cfg.valid_span_s[0] - 1e-9:
        raise InputError(
            f"session {plan.file}: no room for a {cfg.valid_span_s[0]} s valid span "
            f"before the brake in a {duration:.1f} s session"
        )
    k_brake = int(round(t_brake * fs))
    valid_stop = k_brake - int(round(margin * fs))
    valid_start = valid_stop - int(round(span * fs))
    return _Timing(v_set, duration, t_brake, k_brake, valid_start, valid_stop)


@dataclass(frozen=True)
class _Motion:
    """Step 2, the speed history: up to the brake light, then the stop and standstill."""

    v_pre: np.ndarray  # speed before the brake light, m/s
    v: np.ndarray  # speed over the whole session, m/s
    decel: np.ndarray  # deceleration over the whole session, m/s^2
    v_b: float  # speed at the brake light, m/s
    trial: brakes.BrakeTrial
    k_stop: int  # samples from the brake light to standstill
    dist_m: float  # stopping distance


def _stop(v_b: float, trial: brakes.BrakeTrial, n_rel: int, fs: float):
    """The stop from ``v_b``: ``(decel, v, k_stop, dist_m)`` from the brake light on, at least
    half a second of standstill after it (a slippery trial may need longer than planned)."""
    while True:
        decel_rel = brakes.decel_profile(np.arange(n_rel) / fs, trial)
        try:
            v_rel, k_stop, dist_m = brakes.integrate_stop(v_b, decel_rel, fs)
        except ValueError:
            n_rel *= 2
            continue
        if k_stop + int(0.5 * fs) <= n_rel:
            break
        n_rel = k_stop + int(0.5 * fs)
    decel_rel = np.where(np.arange(n_rel) < k_stop, decel_rel, 0.0)
    return decel_rel, v_rel, k_stop, dist_m


def _speed_history(
    rc: np.random.Generator,
    trial_ss: np.random.SeedSequence,
    timing: _Timing,
    cfg: ProtocolConfig,
    params: SimParams,
    mu_mean: float,
) -> _Motion:
    """Wander (conditions stream) up to the brake light, then the trial's stop."""
    fs = cfg.sample_rate
    wander = _ou_wander(rc, timing.k_brake, fs, cfg.speed_wander)
    v_pre = timing.v_set * (1.0 + wander)
    v_b = float(v_pre[-1])
    trial = brakes.draw_trial(np.random.default_rng(trial_ss), params.brakes, mu_mean)
    n_rel = int((timing.duration - timing.t_brake) * fs)
    decel_rel, v_rel, k_stop, dist_m = _stop(v_b, trial, n_rel, fs)
    v = np.concatenate([v_pre, v_rel])
    decel = np.concatenate([np.zeros(timing.k_brake), decel_rel])
    return _Motion(v_pre, v, decel, v_b, trial, k_stop, dist_m)


def _front_axle_m(params: SimParams) -> float:
    """Where the front axle starts on the road's grid, m (the rear starts at 1 m)."""
    return params.vehicle.wheelbase_m + 1.0


@dataclass(frozen=True)
class _Road:
    """Step 3's road: its grid, each side's track under the tyre, the texture's envelope."""

    grid: np.ndarray  # positions, m
    tracks: dict[str, np.ndarray]  # "L", "R": the profile the contact patch sees, m
    tex_env: np.ndarray  # the texture under a tread block, m
    joints_at: np.ndarray  # joint positions, m


def _road(
    rc: np.random.Generator,
    x: np.ndarray,
    motion: _Motion,
    params: SimParams,
    surf: SurfaceParams,
    fs: float,
) -> _Road:
    """The road under the wheels, on a distance grid fine enough to be alias-free in time.

    The road's length must not depend on the trial: the FFT synthesis (and every draw
    after it from the conditions stream) changes with the grid length, so a grid cut to
    this trial's stop would change the road, hence the signal, before the brake. It covers
    the longest stop any trial can make (lowest friction, deepest ABS dip).
    """
    veh, tp, b, v_b = params.vehicle, params.tire, params.brakes, motion.v_b
    dx = max(1e-3, float(motion.v.max()) / (0.8 * fs))
    worst_stop = v_b * (b.lag_s[1] + b.rise_s[1]) + v_b**2 / (
        2 * brakes.MU_RANGE[0] * G * (1 - b.abs_depth[1])
    )
    road_len = max(float(np.sum(motion.v_pre) / fs) + worst_stop, float(x[-1]))
    grid_n = int((road_len + _front_axle_m(params) + 1.0) / dx) + 2
    grid = np.arange(grid_n) * dx
    left = road.synth_profile(rc, grid_n, dx, surf.gd_n0_m3)
    other = road.synth_profile(rc, grid_n, dx, surf.gd_n0_m3)
    rho = veh.track_coherence
    right = rho * left + np.sqrt(1 - rho * rho) * other
    joints_at = road.joint_positions(rc, grid[-1], surf.joint_spacing_m, surf.joint_jitter_m)
    faulting = surf.faulting_m * rc.standard_normal(joints_at.size)
    joints = road.joint_profile(grid, joints_at, faulting, surf.joint_width_m, surf.joint_depth_m)
    texture = road.tining_profile(
        rc,
        grid,
        surf.tining_spacing_m,
        surf.tining_jitter_m,
        surf.tining_width_m,
        surf.tining_depth_m,
    ) + road.macrotexture(
        rc, grid_n, dx, surf.macro_rms_m, surf.macro_min_m, surf.macro_max_m, surf.macro_slope
    )
    tracks = {
        side: road.envelope_moving_average(prof + joints, dx, tp.contact_length_m)
        for side, prof in (("L", left), ("R", right))
    }
    tex_env = road.envelope_first_order(texture, dx, tp.tread_block_m)
    return _Road(grid, tracks, tex_env, joints_at)


def _corners(
    rc: np.random.Generator,
    x: np.ndarray,
    v: np.ndarray,
    rd: _Road,
    car: Vehicle,
    params: SimParams,
    surf: SurfaceParams,
    fs: float,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Step 3's tyre excitation and step 4's quarter cars: each corner's response."""
    veh, tp = params.vehicle, params.tire
    x_front0 = _front_axle_m(params)
    circ = tire.circumference(tp.rolling_radius_m)
    wheel_phase = rc.uniform(0.0, circ, size=4)
    # the car's factor last: at 1 the product is the one before the family, bit for bit
    tread_force_n = surf.tread_gain * tp.pitch_force_n * (v / 10.0) ** tp.pitch_force_speed_exp
    tread_gain = tread_force_n * car.tread_factor
    corners = {}
    for c, (name, offset) in enumerate(
        (("FL", x_front0), ("FR", x_front0), ("RL", 1.0), ("RR", 1.0))
    ):
        xc = x + offset
        zr = np.interp(xc, rd.grid, rd.tracks[name[1]])
        s = xc + wheel_phase[c]
        fw = (
            tp.texture_stiffness_n_m * np.interp(xc, rd.grid, rd.tex_env)
            + tread_gain * tire.pitch_excitation(s, car.pitch_seq, circ, tp.pitch_pulse_m)
            + tire.radial_force_variation(s, circ, tp.rfv_n, car.rfv_harmonics_n, car.rfv_phases)
        )
        if car.imbalance_kg_m:  # the same wheel angle: the imbalance turns with the tyre
            fw = fw + tire.imbalance_force(
                s, v, tp.rolling_radius_m, car.imbalance_kg_m, car.imbalance_phases[c]
            )
        corners[name] = vehicle.quarter_car_response(zr, fw, veh, fs)
    return corners


def _windshield(
    corners: dict[str, tuple[np.ndarray, np.ndarray]],
    motion: _Motion,
    params: SimParams,
    fs: float,
    noise_ss: np.random.SeedSequence,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step 4's body and structure at the windshield mount: ``(ax, ay, az)``, m/s^2."""
    veh, decel = params.vehicle, motion.decel
    wf, wr = vehicle.windshield_weights(veh)
    acc = {k: v_[0] for k, v_ in corners.items()}
    force = {k: v_[1] for k, v_ in corners.items()}
    a_front = 0.5 * (acc["FL"] + acc["FR"])
    a_rear = 0.5 * (acc["RL"] + acc["RR"])
    h = veh.windshield_height_m
    heave = wf * a_front + wr * a_rear
    roll = h * (wf * (acc["FL"] - acc["FR"]) + wr * (acc["RL"] - acc["RR"])) / veh.track_m
    pitch_body = h * (a_front - a_rear) / veh.wheelbase_m
    total_mass = 4 * (veh.sprung_mass_kg + veh.unsprung_mass_kg)
    fore_aft = veh.longitudinal_coupling * sum(force.values()) / total_mass
    hf = vehicle.modal_path(
        force["FL"] + force["FR"] + 0.5 * (force["RL"] + force["RR"]), veh.modes, fs
    )
    theta = vehicle.pitch_response(decel, veh, fs)
    theta_dd = vehicle.causal_second_derivative(theta, fs)
    ax = -decel - G * np.sin(theta) + pitch_body + fore_aft + hf[:, 0]
    ay = roll + hf[:, 1]
    az = heave + hf[:, 2] - theta_dd * veh.windshield_from_front_axle_m
    # Its own stream, a child of the noise stream: the sensor noise keeps its draws.
    aero = vehicle.aero_buffet(motion.v, veh, fs, np.random.default_rng(noise_ss.spawn(1)[0]))
    if aero is not None:
        ax, ay, az = ax + aero[:, 0], ay + aero[:, 1], az + aero[:, 2]
    return ax, ay, az


def _engine(
    rc: np.random.Generator, v: np.ndarray, timing: _Timing, params: SimParams, fs: float
) -> tuple[int, np.ndarray]:
    """Step 4's engine: ``(gear before the brake, its vibration in g)``. This trial's shift
    points; coast-down downshifts 3 mph lower while braking."""
    pt, k_brake, n = params.powertrain, timing.k_brake, v.size
    shifts = np.array([rc.uniform(*r) for r in pt.upshift_mph])
    gear_pre = powertrain.gear_for_speed(timing.v_set, shifts)
    gear = np.full(n, gear_pre)
    # The gear is re-chosen every 250 samples (10 ms at 25 kHz) and held between: one
    # schedule lookup a step, not one a sample (half the time of a session went there).
    held = powertrain.gears_for_speeds(v[k_brake::250], shifts - 3.0)
    gear[k_brake:] = np.repeat(held, 250)[: n - k_brake]
    gear[k_brake:] = np.minimum(gear[k_brake:], gear_pre)
    rpm = powertrain.engine_rpm(
        v,
        gear,
        pt,
        params.tire.rolling_radius_m,
        rc.uniform(*pt.converter_slip),
        rc.uniform(*pt.idle_rpm),
    )
    return gear_pre, powertrain.engine_vibration(rpm, pt, fs, rc.uniform(0, 2 * np.pi, 3))


def _speed_channel(
    plan: SessionPlan,
    cfg: ProtocolConfig,
    params: SimParams,
    car: Vehicle,
    v_pre: np.ndarray,
    timing: _Timing,
) -> tuple[float, dict]:
    """Step 6, the CAN speed, from the speed before the brake light (v_pre) and its own
    stream: ``(valid-span median, mph; the extras it adds)``."""
    start, stop = timing.valid_start, timing.valid_stop
    measured, ratio = speedometer.session_speed(
        v_pre,
        cfg.sample_rate,
        start,
        stop,
        params.tire.rolling_radius_m,
        car.tread_wear_m,
        params.speedometer,
        np.random.default_rng(speedometer_seed(cfg, plan.index)),
    )
    extras = {
        "speedometer_ratio": ratio,
        "valid_speed_mps": float(np.median(v_pre[start:stop])),
    }
    return measured, extras


def simulate_session(
    plan: SessionPlan,
    cfg: ProtocolConfig,
    params: SimParams,
    car: Vehicle,
    seeds: tuple[np.random.SeedSequence, ...] | None = None,
    exact_speed_mps: float | None = None,
) -> SimSession:
    """Simulate one session from physics, in the steps of the module's docstring.

    The conditions stream is drawn in the steps' order (the plan, the wander, the road,
    the wheels' phases, the engine): a step moved would change every draw after it.

    Args:
        plan: the schedule row.
        cfg: the protocol.
        params: physics parameters.
        car: the test car.
        seeds: (conditions, trial, noise) streams; default from the data set's seed.
        exact_speed_mps: force the exact speed (physics tests); default drawn.
    """
    cond_ss, trial_ss, noise_ss = seeds or session_seeds(cfg, plan.index)
    rc = np.random.default_rng(cond_ss)
    fs = cfg.sample_rate
    surf = params.surface(plan.surface)

    timing = _plan_timing(plan, cfg, params, surf.mu_mean, rc, exact_speed_mps)  # 1
    motion = _speed_history(rc, trial_ss, timing, cfg, params, surf.mu_mean)  # 2
    v = motion.v
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / fs)])  # rolled, m
    rd = _road(rc, x, motion, params, surf, fs)  # 3
    corners = _corners(rc, x, v, rd, car, params, surf, fs)  # 3, 4
    ax, ay, az = _windshield(corners, motion, params, fs, noise_ss)  # 4
    gear_pre, engine = _engine(rc, v, timing, params, fs)  # 4

    # 5. Specific force in g (gravity on z), then the sensor chain.
    phys = np.stack([ax, ay, az], axis=1) / G + engine
    phys[:, 2] += 1.0
    rec = sensor.measure(phys, params.sensor, fs, np.random.default_rng(noise_ss))

    trial, v_b = motion.trial, motion.v_b
    expected_m = brakes.expected_distance(v_b, surf.mu_mean, params.brakes)
    extras = {
        "gear": gear_pre,
        "joints_m": rd.joints_at,
        "lag_s": trial.lag_s,
        "rise_s": trial.rise_s,
    }
    measured = None
    if cfg.speed_channel:  # 6
        measured, more = _speed_channel(plan, cfg, params, car, motion.v_pre, timing)
        extras.update(more)
    return SimSession(
        plan=plan,
        signal_g=rec,
        valid_start=int(timing.valid_start),
        valid_stop=int(timing.valid_stop),
        brake_index=int(timing.k_brake),
        stop_index=int(timing.k_brake + motion.k_stop),
        speed_mps=v_b,
        mu=trial.mu,
        true_distance_ft=motion.dist_m / FT,
        expected_distance_ft=expected_m / FT,
        label_ft=brakes.read_marker(motion.dist_m, trial.reading_error_ft),
        extras=extras,
        measured_speed_mph=measured,
    )
