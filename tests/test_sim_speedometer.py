"""The simulator's CAN wheel-based vehicle speed (sim/speedometer.py, simulate --speed-channel).

The mechanism against closed forms (a constant speed reads ratio x speed rounded to the
J1939 step; a ramp's median is its mid-span speed), the per-car and per-session parts of
the rolling-radius error, the on/off byte identity of everything else, and the channel
reaching data_entry.csv, load_dataset and the `measured_speed` reference row. Sessions
are simulated at 2-5 kHz: only the speed history and the index files matter here.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from brakedist import load_dataset
from brakedist.cli import app
from brakedist.data.windows import build_windows
from brakedist.errors import InputError
from brakedist.sim import ProtocolConfig, SimParams, load_params, simulate_dataset
from brakedist.sim.batch import recipe_text
from brakedist.sim.plan import SessionPlan
from brakedist.sim.protocol import make_vehicle, simulate_session
from brakedist.sim.speedometer import (
    can_frames,
    measured_speed_mph,
    radius_ratio,
    session_speed,
)
from brakedist.units import MPH

PARAMS = SimParams()
SP = PARAMS.speedometer
RES = SP.resolution_mps  # 1/256 km/h in m/s
R_TYRE = PARAMS.tire.rolling_radius_m


def _params(**speedometer) -> SimParams:
    return replace(PARAMS, speedometer=replace(SP, **speedometer))


# ---- the mechanism, closed forms ------------------------------------------------------


def test_j1939_step_and_radius_ratio_closed_forms():
    assert RES * 3.6 * 256 == pytest.approx(1.0, rel=1e-12)  # 1/256 km/h per bit
    assert radius_ratio(R_TYRE, 0.0, 0.0) == 1.0
    # The legal-minimum tyre on an ECU set for it new: 6.4 mm on 0.323 m reads 1.98 % high.
    assert radius_ratio(R_TYRE, 6.4e-3, 0.0) == pytest.approx(1.0198142, abs=1e-7)
    assert radius_ratio(R_TYRE, 0.0, 0.002) == pytest.approx(1 / 1.002, rel=1e-12)


@pytest.mark.parametrize("k", [1.0, 1.0123, 0.991])
def test_constant_speed_reads_k_times_the_speed_on_the_j1939_grid(k):
    fs, v0 = 1000.0, 8.0
    t, v = can_frames(np.full(5000, v0), fs, k, SP, phase_s=0.007)
    np.testing.assert_allclose(np.diff(t), SP.message_period_s, rtol=1e-9)
    assert t[0] == pytest.approx(0.007) and t[-1] <= 4.999
    np.testing.assert_allclose(v / RES, np.round(v / RES), atol=1e-6)  # whole bits
    m = measured_speed_mph(t, v, fs, 1000, 4000) * MPH
    assert m == pytest.approx(np.round(k * v0 / RES) * RES, abs=1e-12)
    assert abs(m - k * v0) <= RES / 2 + 1e-12


@pytest.mark.parametrize("phase_s", [0.0, 0.013])
def test_a_ramps_median_is_its_mid_span_speed(phase_s):
    # v = 5 m/s + 1 m/s^2 t: linear between frames is exact, so without quantisation the
    # median over [2 s, 4 s) is the true one; a frame clock off by one period would move it
    # by 0.02 m/s, one sample by 1 mm/s.
    fs = 1000.0
    v = 5.0 + np.arange(6000) / fs
    true = float(np.median(v[2000:4000]))
    t, vc = can_frames(v, fs, 1.0, _params(resolution_mps=0.0).speedometer, phase_s)
    assert measured_speed_mph(t, vc, fs, 2000, 4000) * MPH == pytest.approx(true, abs=1e-9)
    t, vc = can_frames(v, fs, 1.0, SP, phase_s)
    assert abs(measured_speed_mph(t, vc, fs, 2000, 4000) * MPH - true) <= RES


def test_session_radius_change_has_the_stated_spread_and_its_own_draws():
    fs, v = 1000.0, np.full(3000, 9.0)
    # Off by default (params.py says why); the mechanism itself at a stated 0.2 %.
    assert SP.session_radius_sigma == 0.0
    p = _params(resolution_mps=0.0, session_radius_sigma=0.002).speedometer
    ratios = np.array(
        [
            session_speed(v, fs, 500, 2500, R_TYRE, 0.0, p, np.random.default_rng(i))[1]
            for i in range(400)
        ]
    )
    # ratio = 1 / (1 + e), e ~ N(0, 0.002): std of 1/ratio - 1 is 0.002 (+-15 % at n = 400)
    assert np.std(1 / ratios - 1) == pytest.approx(0.002, rel=0.15)
    a = session_speed(v, fs, 500, 2500, R_TYRE, 0.0, p, np.random.default_rng(1))
    assert a == session_speed(v, fs, 500, 2500, R_TYRE, 0.0, p, np.random.default_rng(1))


def test_a_message_period_longer_than_the_recording_is_refused():
    t, v = can_frames(
        np.full(100, 8.0), 1000.0, 1.0, _params(message_period_s=1.0).speedometer, 0.5
    )
    with pytest.raises(InputError, match="message_period_s"):
        measured_speed_mph(t, v, 1000.0, 10, 90)


# ---- simulated sessions ---------------------------------------------------------------

CFG_2K = ProtocolConfig(sample_rate=2000.0, speed_channel=True)
PLANS = [SessionPlan(0, "a.csv", "asphalt", 15.0), SessionPlan(1, "b.csv", "concrete", 25.0)]


def _sessions(params: SimParams, cfg: ProtocolConfig = CFG_2K):
    car = make_vehicle(cfg, params)
    return [simulate_session(p, cfg, params, car) for p in PLANS]


def test_zero_errors_read_the_true_valid_span_speed():
    for s in _sessions(_params(tread_wear_m=(0.0, 0.0), session_radius_sigma=0.0)):
        assert s.extras["speedometer_ratio"] == 1.0
        assert abs(s.measured_speed_mph * MPH - s.extras["valid_speed_mps"]) <= RES
        # The valid span's speed is the brake-light speed up to the driver's 0.2 % wander.
        assert s.measured_speed_mph * MPH == pytest.approx(s.speed_mps, rel=0.01)


def test_a_radius_mismatch_of_k_reads_k_times_the_true_speed():
    wear = 4.0e-3
    k = (R_TYRE + wear) / R_TYRE  # 1.01238
    for s in _sessions(_params(tread_wear_m=(wear, wear), session_radius_sigma=0.0)):
        assert s.extras["speedometer_ratio"] == pytest.approx(k, rel=1e-12)
        v = s.extras["valid_speed_mps"]
        assert s.measured_speed_mph * MPH / v == pytest.approx(k, abs=RES / v)


def test_tread_wear_is_drawn_once_per_car():
    def wear(**kw):
        return make_vehicle(ProtocolConfig(**kw), PARAMS).tread_wear_m

    lo, hi = SP.tread_wear_m
    assert wear(seed=0) == wear(seed=7, car_seed=0)  # fresh sessions of the same car
    assert wear(seed=5, car_seed=3) == wear(seed=3)
    cars = [wear(seed=s) for s in range(6)]
    assert len(set(cars)) == 6 and all(lo <= w <= hi for w in cars)
    # ... and it reaches the sessions: two seeds of one car read with one ratio.
    p = _params(session_radius_sigma=0.0)
    same = [_sessions(p, replace(CFG_2K, seed=s, car_seed=0))[0] for s in (0, 7)]
    other = _sessions(p, replace(CFG_2K, seed=7))[0]
    assert same[0].extras["speedometer_ratio"] == same[1].extras["speedometer_ratio"]
    assert other.extras["speedometer_ratio"] != same[0].extras["speedometer_ratio"]
    assert same[0].extras["speedometer_ratio"] == radius_ratio(R_TYRE, wear(seed=0), 0.0)


def test_the_channel_changes_no_signal_sample_and_no_truth():
    on = simulate_session(PLANS[1], CFG_2K, PARAMS, make_vehicle(CFG_2K, PARAMS))
    off_cfg = replace(CFG_2K, speed_channel=False)
    off = simulate_session(PLANS[1], off_cfg, PARAMS, make_vehicle(off_cfg, PARAMS))
    assert off.measured_speed_mph is None and on.measured_speed_mph > 0
    np.testing.assert_array_equal(on.signal_g, off.signal_g)
    for f in ("valid_start", "valid_stop", "speed_mps", "mu", "true_distance_ft", "label_ft"):
        assert getattr(on, f) == getattr(off, f), f


# ---- data sets, the CLI and the reference row -----------------------------------------

TINY = ProtocolConfig(sessions_per_surface=3, sample_rate=5000.0, seed=3)
TINY_ARGS = ["--sessions-per-surface", "3", "--sample-rate", "5000", "--seed", "3", "--quiet"]


@pytest.fixture(scope="module")
def sets(tmp_path_factory) -> tuple[Path, Path]:
    """The same tiny protocol without the channel (API) and with it (CLI)."""
    root = tmp_path_factory.mktemp("speedo")
    off = simulate_dataset(root / "off", TINY, progress=False, workers=1)
    r = CliRunner().invoke(app, ["simulate", str(root / "on"), *TINY_ARGS, "--speed-channel"])
    assert r.exit_code == 0, r.output
    return off, root / "on"


def test_on_and_off_sets_differ_only_in_the_measured_speed_column(sets):
    off, on = sets
    files = sorted(p.name for p in (off / "brake_data_csv").iterdir())
    assert len(files) == 6
    for name in files:
        assert (on / "brake_data_csv" / name).read_bytes() == (
            off / "brake_data_csv" / name
        ).read_bytes(), name
    assert (on / "truth.csv").read_bytes() == (off / "truth.csv").read_bytes()
    off_lines = (off / "data_entry.csv").read_text().splitlines()
    on_lines = (on / "data_entry.csv").read_text().splitlines()
    assert "measured_speed_mph" not in off_lines[0]
    assert on_lines[0] == off_lines[0] + ",measured_speed_mph"
    assert [ln.rsplit(",", 1)[0] for ln in on_lines] == off_lines
    rec_on = json.loads((on / "simulation.json").read_text())
    rec_off = json.loads((off / "simulation.json").read_text())
    assert rec_on["protocol"].pop("speed_channel") is True
    assert rec_off["protocol"].pop("speed_channel") is False
    assert rec_on == rec_off


def test_shards_write_the_same_speed_column(sets, tmp_path):
    _, on = sets
    out = tmp_path / "sharded"
    cfg = replace(TINY, speed_channel=True)
    for i in (1, 0):
        simulate_dataset(out, cfg, progress=False, workers=1, shard=(i, 2))
    for name in ("data_entry.csv", "truth.csv", "simulation.json"):
        assert (out / name).read_bytes() == (on / name).read_bytes(), name


def test_on_set_validates_loads_and_gains_the_measured_speed_row(sets):
    from brakedist.experiments.scoring import references_on

    off, on = sets
    v = CliRunner().invoke(app, ["validate", str(on), "--quiet", "--json"])
    assert v.exit_code == 0, v.output
    ds = load_dataset(on, progress=False)
    m = ds.measured_speeds_mph
    assert m.shape == (6,) and np.isfinite(m).all()
    # Within the error budget of the truth: wear 0-2 %, 0.2 % per session, 0.2 % wander.
    true_mps = np.array([ds.truth[e.file].speed_mps for e in ds.entries])
    assert np.all(np.abs(m * MPH / true_mps - 1) < 0.03), m * MPH / true_mps
    assert not np.allclose(m, ds.speeds_mph)  # not the nominal speed
    table = build_windows(ds, range(6), 2000, hop=2000)
    train = table.subset(np.isin(table.session, [0, 1, 3, 4]))
    test = table.subset(np.isin(table.session, [2, 5]))
    refs = references_on(ds, train, ds, test)
    assert "measured_speed" in refs
    assert refs["measured_speed"].shape == (len(test),)
    assert np.isfinite(refs["measured_speed"]).all()
    ds_off = load_dataset(off, progress=False)
    assert np.isnan(ds_off.measured_speeds_mph).all()
    t_off = build_windows(ds_off, range(6), 2000, hop=2000)
    tr_off = t_off.subset(np.isin(t_off.session, [0, 1, 3, 4]))
    te_off = t_off.subset(np.isin(t_off.session, [2, 5]))
    assert "measured_speed" not in references_on(ds_off, tr_off, ds_off, te_off)


def test_fresh_sets_inherit_the_channel_and_old_recipes_still_load(tmp_path):
    from brakedist.experiments.fresh import fresh_config
    from brakedist.experiments.profiles import get_profile

    prof = get_profile("quick")
    data = tmp_path / "d"
    data.mkdir()
    (data / "simulation.json").write_text(recipe_text(replace(TINY, speed_channel=True), PARAMS))
    cfg = fresh_config(data, prof, 3, None)
    assert cfg.speed_channel is True and cfg.car_seed == 3 and cfg.seed == 1003
    old = {"sessions_per_surface": 5, "seed": 3, "car_seed": None, "speeds_mph": [15.0]}
    (data / "simulation.json").write_text(json.dumps({"protocol": old}))
    assert fresh_config(data, prof, 3, None).speed_channel is False


def test_speedometer_parameters_come_from_the_params_file(tmp_path):
    good = tmp_path / "p.toml"
    good.write_text("[speedometer]\nmessage_period_s = 0.1\ntread_wear_m = [0.001, 0.002]\n")
    p = load_params(good).speedometer
    assert p.message_period_s == 0.1 and p.tread_wear_m == (0.001, 0.002)
    bad = tmp_path / "b.toml"
    bad.write_text("[speedometer]\nbogus = 1\n")
    with pytest.raises(InputError, match="bogus"):
        load_params(bad)
    zero = tmp_path / "z.toml"
    zero.write_text("[speedometer]\nmessage_period_s = 0\n")
    r = CliRunner().invoke(
        app, ["simulate", str(tmp_path / "x"), *TINY_ARGS, "--speed-channel", "--params", str(zero)]
    )
    assert r.exit_code == 2 and "message_period_s" in r.stderr, r.output
    assert not (tmp_path / "x").exists()


def test_help_lists_the_option():
    r = CliRunner().invoke(app, ["simulate", "--help"])
    assert r.exit_code == 0 and "--speed-channel" in r.output


def test_a_recipe_from_before_the_field_counts_as_the_default(tmp_path):
    """A data set simulated before ``speed_channel`` existed is the same protocol with the
    option off, so reproduce does not simulate it again; with it on, it is not."""
    import json
    from dataclasses import asdict, replace

    from brakedist.experiments.fresh import simulated_with
    from brakedist.sim import ProtocolConfig

    cfg = ProtocolConfig(sessions_per_surface=2, seed=5)
    proto = json.loads(json.dumps(asdict(cfg), default=list))
    del proto["speed_channel"]
    (tmp_path / "data_entry.csv").write_text("label_ft,file,valid_start,valid_stop,speed_mph\n")
    (tmp_path / "simulation.json").write_text(json.dumps({"protocol": proto}))
    assert simulated_with(tmp_path, cfg)
    assert not simulated_with(tmp_path, replace(cfg, speed_channel=True))
    assert not simulated_with(tmp_path, replace(cfg, seed=6))
