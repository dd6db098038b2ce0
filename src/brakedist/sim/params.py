"""Simulator parameters: frozen dataclasses in SI units, each default with its source.

Sources are named in brackets; ``L`` marks a stated assumption of ours (a value the
literature brackets but does not pin for this car). Every parameter can be overridden
from a TOML file (``brakedist simulate --params FILE``) whose tables mirror the
dataclasses below: ``[vehicle]``, ``[tire]``, ``[powertrain]``, ``[brakes]``,
``[sensor]``, ``[speedometer]``, ``[cabin]``, ``[road.asphalt]``, ``[road.concrete]``.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from brakedist.errors import InputError
from brakedist.sim import param_checks


@dataclass(frozen=True)
class Mode:
    """One structural mode of the tyre-force -> windshield path.

    Accelerance of a single-degree-of-freedom mode: a/F = (s^2 / m) / (s^2 + 2 z w s + w^2),
    i.e. 1/m above resonance, Q/m at resonance.

    Args:
        freq_hz: natural frequency, Hz.
        zeta: damping ratio, -.
        mass_kg: modal mass seen from the tyre contact, kg.
        axes: participation at the windshield mount along (x, y, z), -.
    """

    freq_hz: float
    zeta: float
    mass_kg: float
    axes: tuple[float, float, float]


def _default_modes() -> tuple[Mode, ...]:
    # L: body and glazing modes of a mid-size sedan. Body bending/torsion sits at 25-40 Hz,
    # the windshield panel's first modes at 40-120 Hz, the tyre cavity resonance near
    # 200-230 Hz for a 17-inch tyre (a speed-independent line, a realistic confound),
    # and a few broad panel modes above. Modal masses are chosen so that windshield
    # vibration at 15-25 mph on smooth roads is some tens of mg rms.
    return (
        Mode(30.0, 0.06, 2500.0, (0.3, 0.25, 1.0)),
        Mode(62.0, 0.05, 700.0, (0.5, 0.3, 1.0)),
        Mode(215.0, 0.05, 2500.0, (0.6, 0.3, 1.0)),
        Mode(420.0, 0.15, 2500.0, (0.7, 0.5, 1.0)),
        Mode(780.0, 0.15, 3000.0, (0.6, 0.6, 1.0)),
        Mode(1500.0, 0.15, 4000.0, (0.5, 0.5, 1.0)),
    )


@dataclass(frozen=True)
class VehicleParams:
    """Body and suspension of a 2018 Ford Fusion class sedan."""

    sprung_mass_kg: float = 365.0  # per corner [published sedan quarter-car set]
    unsprung_mass_kg: float = 40.0  # per corner [same]
    suspension_stiffness_n_m: float = 19_960.0  # [same]
    suspension_damping_n_s_m: float = 1_290.0  # [same]
    tire_stiffness_n_m: float = 175_500.0  # [same]
    wheelbase_m: float = 2.85  # 2018 Fusion: 112.2 in [manufacturer data]
    track_m: float = 1.58  # 62.3 in [manufacturer data]
    windshield_from_front_axle_m: float = 0.7  # L: sensor near the base of the glass
    windshield_height_m: float = 0.6  # L: above the roll/pitch axes
    pitch_per_decel_rad_s2_m: float = 0.0035  # L: ~1.8 deg of dive at 0.9 g
    pitch_freq_hz: float = 1.3  # L: body pitch mode
    pitch_zeta: float = 0.45  # L: damped dive/rebound
    track_coherence: float = 0.7  # L: left/right road correlation
    longitudinal_coupling: float = 0.15  # L: fore-aft share of vertical tyre force
    # Aerodynamic buffeting of the glass (vehicle.aero_buffet): turbulent wall pressure
    # scales with the dynamic pressure rho v^2 / 2 [Bull 1996; Goody 2004], so its rms
    # grows as v^2. Off (0) in the default car, L; a robustness row turns it on.
    aero_g_at_30mps: float = 0.0  # rms at the mount at 30 m/s, g
    aero_speed_exp: float = 2.0  # rms ~ v^exp [dynamic pressure]
    aero_corner_hz: float = 500.0  # L: first-order roll-off of the broadband spectrum
    modes: tuple[Mode, ...] = field(default_factory=_default_modes)


@dataclass(frozen=True)
class TireParams:
    """Tyre 235/50R17: geometry, tread pattern and non-uniformity."""

    rolling_radius_m: float = 0.323  # 235/50R17 [tyre size arithmetic, ~3% deflection]
    pitches: int = 67  # L: 60-75 typical for passenger tread
    pitch_ratios: tuple[float, ...] = (0.8, 1.0, 1.2)  # L: three-pitch sequencing
    pitch_force_n: float = 30.0  # L: block-impact force per corner at 10 m/s
    pitch_force_speed_exp: float = 0.5  # L: impact force grows with speed, sub-linearly
    pitch_pulse_m: float = 0.02  # L: width of one block-edge impact along the road
    rfv_n: float = 40.0  # first-harmonic radial force variation [typical uniformity specs]
    # Higher harmonics of the radial force variation, N, of wheel orders 2, 3, ... (entry i is
    # order i + 2): runout, stiffness variation and splices put force at every wheel order,
    # not the first alone. Added to what the cabin family draws for the car (``CabinParams``:
    # the real cars' low orders times a per-car factor); the profile
    # src/brakedist/sim/profiles/real_cabin.toml sets them from a real recording, family off.
    rfv_harmonics_n: tuple[float, ...] = ()
    contact_length_m: float = 0.12  # L: contact patch, envelopes road profile
    tread_block_m: float = 0.025  # L: envelopes texture (first-order spatial low-pass)
    texture_stiffness_n_m: float = 60_000.0  # L: local tread-texture contact stiffness


#: The low wheel orders of the two real cabins (docs/evidence.md): amplitudes, N, of the radial
#: force variation's harmonics of orders 2-14 (entry i is order i + 2), one per octave band below
#: 80 Hz at 40 km/h, as ``benchmarks/calibrate_cabin_profile.py`` set them from the ISO 532-1
#: car (``benchmarks/results/cabin_profile_calibration.json``); the Volvo 340's 20-80 Hz bands
#: at 120 km/h sit within 1.1 dB of the same tyre. Orders 15-29 took none there.
REAL_LOW_ORDERS_N = (30.63, 30.63, 16.61, 16.61, 16.61, 16.61) + (3.23,) * 7


@dataclass(frozen=True)
class CabinParams:
    """The family of cabins: how bright a car's tyre tones are, drawn once per car.

    Each range is sampled log-uniformly from the car's own stream (``make_vehicle``: the car
    seed), so one car keeps its draw across sessions and data sets, and another car seed is
    another cabin. A range whose ends are equal is that value for every car (the ``bright``
    profile: the first default car, factor 1 and no low orders, no imbalance).

    Args:
        tread_factor: factor on each surface's ``tread_gain`` (one tyre on both), -. From the
            Volvo 340's tracker band (about 0.017 of the first default car's comb, the weakest
            real car) to the first default car's own (1), L: log-uniform between them.
        low_order_factor: factor on :data:`REAL_LOW_ORDERS_N`, -: both real cars' low orders
            agree within about 1 dB; L: +-6 dB around them (0.5-2).
        imbalance_kg_m: residual wheel imbalance ``U = m e``, kg m, per wheel: a rotating
            first-order force ``U omega^2`` that grows with the square of the speed. A 40-60 g
            balance weight at a 0.2 m rim radius is 8-12e-3 kg m (a wheel that needs
            balancing); ISO 21940-11 grade G 16-40 for a car wheel at 25 mph gives about
            1-3e-3 kg m. L: log-uniform 1e-3 to 1.2e-2 (the Volvo's first order, 10.5 dB over
            a 40 N radial force variation at 120 km/h, asks for about 1.2e-2).
    """

    tread_factor: tuple[float, float] = (0.017, 1.0)
    low_order_factor: tuple[float, float] = (0.5, 2.0)
    imbalance_kg_m: tuple[float, float] = (1e-3, 1.2e-2)


@dataclass(frozen=True)
class SurfaceParams:
    """One test surface: ISO 8608 profile level, joints and texture.

    Args:
        gd_n0_m3: ISO 8608 displacement PSD at n0 = 0.1 cycle/m, m^3.
        joint_spacing_m: transverse joint spacing (0 = no joints), m.
        joint_jitter_m: slab-to-slab spacing variation (1 sigma), m.
        faulting_m: step height between slabs (1 sigma), m.
        joint_width_m: saw-cut width, m.
        joint_depth_m: how far a tyre dips into the cut, m.
        tining_spacing_m: transverse tining centres (0 = none), m.
        tining_jitter_m: tine-to-tine variation (1 sigma), m.
        tining_width_m: groove width, m.
        tining_depth_m: groove depth, m.
        macro_rms_m: random macrotexture rms height, m.
        macro_min_m: shortest macrotexture wavelength, m.
        macro_max_m: longest macrotexture wavelength, m.
        macro_slope: the macrotexture's height PSD falls as n^-macro_slope over its band, -
            (0, flat, on both surfaces, L; laser profiles of asphalt fall about as n^-2
            over 10-400 cycle/m, a robustness row).
        mu_mean: mean friction utilisation in an ABS stop, -.
        tread_gain: tread-pitch excitation on this surface relative to the tyre's own, -
            (L: 1 on both surfaces; a 2025 study of in-car audio found that tread tones
            tracked speed on concrete but gave no distinct frequency on asphalt, so the
            robustness rows lower it on asphalt to 0.1 and 0).
    """

    gd_n0_m3: float
    joint_spacing_m: float
    joint_jitter_m: float
    faulting_m: float
    joint_width_m: float
    joint_depth_m: float
    tining_spacing_m: float
    tining_jitter_m: float
    tining_width_m: float
    tining_depth_m: float
    macro_rms_m: float
    macro_min_m: float
    macro_max_m: float
    mu_mean: float
    tread_gain: float = 1.0
    macro_slope: float = 0.0


def _asphalt() -> SurfaceParams:
    return SurfaceParams(
        gd_n0_m3=16e-6,  # ISO 8608 class A centre [ISO 8608]
        joint_spacing_m=0.0,
        joint_jitter_m=0.0,
        faulting_m=0.0,
        joint_width_m=0.0,
        joint_depth_m=0.0,
        tining_spacing_m=0.0,
        tining_jitter_m=0.0,
        tining_width_m=0.0,
        tining_depth_m=0.0,
        macro_rms_m=0.25e-3,  # L: MPD ~0.6 mm dense-graded asphalt (rms ~ MPD/2.4)
        macro_min_m=0.5e-3,  # texture band 0.5-50 mm [PIARC macrotexture definition]
        macro_max_m=50e-3,
        mu_mean=0.80,  # dry asphalt ABS stop: 0.70-0.85 [published ranges, which differ]
    )


def _concrete() -> SurfaceParams:
    return SurfaceParams(
        gd_n0_m3=12e-6,  # ISO 8608 class A [ISO 8608]; new PCC slightly smoother (L)
        joint_spacing_m=4.3,  # 12-15 ft transverse joints [SUDAS, Caltrans]
        joint_jitter_m=0.05,  # L
        faulting_m=1.0e-3,  # L: ~1 mm average faulting on a sound pavement
        joint_width_m=3.2e-3,  # 1/8 in saw cut [SUDAS]
        joint_depth_m=1.5e-3,  # L: the tread bridges most of the cut
        tining_spacing_m=12.7e-3,  # uniform tining at 1/2 in centres [WisDOT, TRB]
        tining_jitter_m=0.5e-3,  # L
        tining_width_m=3.2e-3,  # 1/8 in tines [WisDOT]
        tining_depth_m=3.0e-3,  # 1/8 in depth [WisDOT]
        macro_rms_m=0.08e-3,  # L: broom-drag microtexture between tines
        macro_min_m=0.5e-3,
        macro_max_m=20e-3,
        mu_mean=0.86,  # dry concrete ABS stop: 0.80-0.90 [published ranges, which differ]
    )


@dataclass(frozen=True)
class PowertrainParams:
    """2.5 L inline-4 with the 6F35 six-speed automatic."""

    gear_ratios: tuple[float, ...] = (4.584, 2.964, 1.912, 1.446, 1.000, 0.746)  # 6F35
    final_drive: float = 3.07  # L
    upshift_mph: tuple[tuple[float, float], ...] = (
        (6.0, 9.0),  # 1-2, L
        (13.0, 17.0),  # 2-3, light throttle [typical]
        (18.0, 23.0),  # 3-4, light throttle [typical]
        (28.0, 33.0),  # 4-5, L
        (38.0, 43.0),  # 5-6, L
    )
    converter_slip: tuple[float, float] = (0.01, 0.04)  # gears 1-3 [typical: a few %]
    idle_rpm: tuple[float, float] = (650.0, 750.0)  # L
    order2_g: float = 0.004  # L: 2nd-order shaking at the windshield at 1500 rpm, g
    order2_axes: tuple[float, float, float] = (0.3, 0.6, 1.0)  # L
    order4_ratio: float = 0.3  # L: 4th order relative to 2nd
    order1_ratio: float = 0.15  # L: residual first-order imbalance


@dataclass(frozen=True)
class BrakeParams:
    """Emergency stop with ABS, from brake light on to standstill."""

    lag_s: tuple[float, float] = (0.05, 0.15)  # brake light -> decel onset, L
    rise_s: tuple[float, float] = (0.15, 0.35)  # linear rise to full decel, L
    mu_sigma: float = 0.035  # L: trial-to-trial friction scatter (tyre/pad temperature)
    abs_hz: tuple[float, float] = (2.0, 15.0)  # ABS modulation frequency [typical]
    abs_depth: tuple[float, float] = (0.05, 0.2)  # L: relative decel ripple
    reading_sigma_ft: float = 0.35  # L: parallax and frame timing of the video reading


@dataclass(frozen=True)
class SensorParams:
    """PCB 356A02 triaxial IEPE accelerometer into a 24-bit delta-sigma ADC."""

    highpass_hz: float = 0.5  # IEPE AC coupling [PCB 356A02 data sheet], first order
    noise_g: float = 0.0005  # broadband resolution ~0.5 mg rms [data sheet], L
    full_scale_g: float = 500.0  # +-5 V at 10 mV/g [data sheet]
    bits: int = 24  # delta-sigma ADC
    antialias_fraction: float = 0.45  # alias-free to 0.45 fs (decimation filter)
    antialias_order: int = 8  # L


@dataclass(frozen=True)
class SpeedometerParams:
    """The CAN wheel-based vehicle speed (``simulate --speed-channel``; :mod:`speedometer`).

    The brake ECU turns the ABS wheel-speed sensors' rotation rate into a speed with the
    rolling radius it is *configured* with, so the channel reads
    ``v_true * r_ecu / r_actual``, quantised and sent at a fixed message rate.
    """

    # Tread worn off the test car's tyres since new, drawn once per car (uniform). New
    # passenger tread is about 8 mm (10/32 in, L: 8-9 mm for touring all-season tyres);
    # the legal minimum is 1.6 mm [EU Directive 89/459/EEC; 2/32 in in most US states].
    tread_wear_m: tuple[float, float] = (0.0, 6.4e-3)
    # L: the rolling radius loses the whole worn depth (an upper bound: a radial tyre's
    # effective radius follows its belt), and the ECU is set for the tyre new, so
    # r_ecu = rolling_radius_m + wear: the channel reads 0 to +2.0 % high on 0.323 m.
    # Per session, the dynamic rolling radius moves with inflation pressure, tyre
    # temperature and load (about 0.2 % rms is plausible: a 35 % pressure loss moves a
    # radial tyre's wheel speed by under 1 % [mechatronicsguy, via Hackaday 2022]). Default
    # 0, because such a change moves the tread-pitch and wheel-order tones by the same
    # factor (they ride on the wheel's rotation, as the channel does), and the simulated
    # tyre keeps one radius: an error on the channel alone would be one the accelerometer
    # is spared, which would flatter it. Set it only to study the channel by itself.
    session_radius_sigma: float = 0.0
    # SAE J1939-71 SPN 84 (wheel-based vehicle speed, PGN 65265 CCVS1): 1/256 km/h per bit.
    resolution_mps: float = 1.0 / 256.0 / 3.6
    # L: 20 ms (50 Hz), as passenger-car brake-ECU speed frames (10-20 ms); J1939's CCVS1
    # goes at 100 ms. The frames' phase against the DAQ clock is drawn per session.
    message_period_s: float = 0.02


@dataclass(frozen=True)
class SimParams:
    """All physics of one simulated vehicle on its test surfaces."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    tire: TireParams = field(default_factory=TireParams)
    powertrain: PowertrainParams = field(default_factory=PowertrainParams)
    brakes: BrakeParams = field(default_factory=BrakeParams)
    sensor: SensorParams = field(default_factory=SensorParams)
    speedometer: SpeedometerParams = field(default_factory=SpeedometerParams)
    cabin: CabinParams = field(default_factory=CabinParams)
    road: dict[str, SurfaceParams] = field(
        default_factory=lambda: {"asphalt": _asphalt(), "concrete": _concrete()}
    )

    def surface(self, name: str) -> SurfaceParams:
        """Parameters of one surface (InputError for an unknown one)."""
        try:
            return self.road[name]
        except KeyError:
            known = ", ".join(sorted(self.road))
            raise InputError(f"unknown surface {name!r}; known: {known}") from None

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, for configs saved beside a data set."""
        return dataclasses.asdict(self)


def _override(obj: Any, table: dict[str, Any], where: str, source: str) -> Any:
    """Replace fields of a frozen dataclass from a TOML table, checking names and values."""
    if not isinstance(table, dict):
        raise InputError(f"[{where}] must be a table of parameters", file=source)
    names = {f.name: f for f in fields(obj)}
    changes: dict[str, Any] = {}
    for key, value in table.items():
        if key not in names:
            raise InputError(f"unknown parameter [{where}] {key}", file=source)
        # Type, range and size from one table (sim.param_checks).
        value = param_checks.checked(type(obj), key, value, where, source)
        changes[key] = value
    return replace(obj, **changes)


def load_params(path: str | Path | None = None) -> SimParams:
    """Defaults, overridden by the tables of a TOML file when one is given.

    Args:
        path: TOML file; None gives the documented defaults.
    """
    params = SimParams()
    if path is None:
        return params
    source = str(path)
    try:
        data = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError("parameter file not found", file=source) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise InputError(f"not valid TOML ({err})", file=source) from None
    return params_from_tables(data, source)


def params_from_tables(data: dict[str, Any], source: str) -> SimParams:
    """Defaults, overridden by tables as a ``--params`` TOML file or a data set's
    ``simulation.json`` ``params`` (:meth:`SimParams.to_dict`) holds them.

    Args:
        data: table name -> {field: value} (``road`` -> surface -> {field: value}).
        source: where the tables came from (named in errors).

    Raises:
        InputError: an unknown table or field, or a value of the wrong type.
    """
    params = SimParams()
    if not isinstance(data, dict):
        raise InputError("parameters must be a table of tables", file=source)
    groups = {}
    for key, table in data.items():
        if key == "road":
            if not isinstance(table, dict):
                raise InputError("[road] must hold one table per surface", file=source)
            road = dict(params.road)
            for surf, stable in table.items():
                base = road.get(surf, _asphalt())
                road[surf] = _override(base, stable, f"road.{surf}", source)
            groups["road"] = road
        elif key in {"vehicle", "tire", "powertrain", "brakes", "sensor", "speedometer", "cabin"}:
            groups[key] = _override(getattr(params, key), table, key, source)
        else:
            raise InputError(f"unknown parameter table [{key}]", file=source)
    params = replace(params, **groups)
    param_checks.check_params(params, source)
    return params
