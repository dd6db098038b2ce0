"""Hostile input on the newer surfaces: ``simulate --params``, ``diagnose``, the launch
environment, ``reproduce --stages`` and the estimator. A table row per kind of damage: each
ends in exit 2 with one line (or the right answer), never a traceback, and leaves a user's
files as they were. A hypothesis fuzz feeds ``--params`` tables and WAV sample formats.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from brakedist.cli import app
from brakedist.diagnose import diagnose_source, from_array
from brakedist.errors import InputError
from brakedist.ranks import current_launch
from brakedist.sim.params import SimParams, params_from_tables
from conftest import write_tiny_dataset

runner = CliRunner()


def _one_line(r, *needles: str) -> str:
    assert r.exit_code == 2, (r.exit_code, r.output[-2000:])
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr[-2000:]
    assert "Traceback" not in r.output
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


# ---- simulate --params: one table of types, ranges and sizes ---------------------------

PARAMS = [
    ("[vehicle]\nsprung_mass_kg = 0\n", "sprung_mass_kg"),
    ("[vehicle]\nunsprung_mass_kg = -40\n", "unsprung_mass_kg"),
    ("[vehicle]\nsprung_mass_kg = true\n", "must be a number"),
    ("[vehicle]\ntire_stiffness_n_m = inf\n", "out of range"),
    ("[vehicle]\nmodes = []\n", "modes must hold"),
    ("[vehicle]\nmodes = [{freq_hz = 30}]\n", "exactly the fields"),
    ("[tire]\nrolling_radius_m = 0\n", "rolling_radius_m"),
    ("[tire]\nrolling_radius_m = nan\n", "out of range"),
    ("[tire]\npitches = 1000000000\n", "pitches"),
    ("[tire]\npitches = -3\n", "pitches"),
    ("[tire]\npitches = 67.5\n", "integer"),
    ("[tire]\npitch_ratios = []\n", "pitch_ratios"),
    ('[tire]\npitch_ratios = "0.8"\n', "must be a list"),
    ('[tire]\npitch_ratios = [1.0, "a"]\n', "pitch_ratios[1]"),
    ("[tire]\nrfv_n = {a = 1}\n", "a table"),
    ("tire = 5\n", "must be a table"),
    ("[tire]\nrfv_harmonics_n = [" + ", ".join(["1.0"] * 200_000) + "]\n", "0-64 entries"),
    ("[road.asphalt]\nmu_mean = -0.8\n", "mu_mean"),
    ("[road.asphalt]\nmu_mean = 0\n", "mu_mean"),
    ("[road.concrete]\ntining_spacing_m = 1e-9\n", "tining_spacing_m"),
    ("[road.asphalt]\nmacro_min_m = 0.1\nmacro_max_m = 0.01\n", "macro_min_m"),
    ("[brakes]\nlag_s = [0.2, 0.1]\n", "(low, high)"),
    ("[powertrain]\ngear_ratios = [3.0, 1.0]\n", "upshift_mph"),
]


@pytest.mark.parametrize(("toml", "needle"), PARAMS, ids=[p[1] for p in PARAMS])
def test_simulate_refuses_impossible_physics_in_one_line(toml, needle, tmp_path):
    f = tmp_path / "p.toml"
    f.write_text(toml)
    out = tmp_path / "ds"
    r = runner.invoke(app, ["simulate", str(out), "--params", str(f), "--quiet"])
    _one_line(r, needle, "p.toml")
    assert not out.exists()


def test_the_defaults_and_a_saved_table_pass_the_checks():
    assert params_from_tables(SimParams().to_dict(), "simulation.json") == SimParams()


_NUM = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**12), 10**12),
    st.booleans(),
    st.text(max_size=5),
)
_VALUE = st.one_of(_NUM, st.lists(_NUM, max_size=5), st.dictionaries(st.text(max_size=5), _NUM))
_FIELDS = {
    "vehicle": ["sprung_mass_kg", "wheelbase_m", "modes", "pitch_zeta"],
    "tire": ["pitches", "pitch_ratios", "rfv_harmonics_n", "rolling_radius_m"],
    "brakes": ["lag_s", "mu_sigma"],
    "sensor": ["bits", "noise_g"],
}


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    table=st.sampled_from(sorted(_FIELDS)),
    data=st.data(),
    value=_VALUE,
)
def test_fuzzed_params_are_taken_or_refused_never_a_crash(table, data, value):
    field = data.draw(st.sampled_from(_FIELDS[table]))
    try:
        params_from_tables({table: {field: value}}, "fuzz.toml")
    except InputError as err:
        assert "fuzz.toml" in str(err) and "\n" not in str(err)


# ---- diagnose: hostile samples, bounded memory, the user's files --------------------------


def _wav(path: Path, x: np.ndarray, fs: int, subtype: str) -> Path:
    sf.write(path, x, fs, subtype=subtype)
    return path


def _sine(fs: int, seconds: float, f: float = 1000.0, amp: float = 0.5) -> np.ndarray:
    return amp * np.sin(2 * np.pi * f * np.arange(int(fs * seconds)) / fs)


def test_a_nan_sample_is_one_line(tmp_path):
    x = _sine(8000, 3).astype(np.float32)
    x[1000] = np.nan
    r = runner.invoke(app, ["diagnose", str(_wav(tmp_path / "n.wav", x, 8000, "FLOAT"))])
    _one_line(r, "sample 1000", "nan")


def test_one_huge_finite_sample_is_no_traceback(tmp_path):
    x = _sine(8000, 3).astype(np.float32)
    x[1000] = 1e38
    r = runner.invoke(app, ["diagnose", str(_wav(tmp_path / "h.wav", x, 8000, "FLOAT")), "--json"])
    assert r.exit_code == 0, r.output[-2000:]
    assert "NaN" not in r.stdout


def test_a_float_sine_at_half_scale_is_not_clipped(tmp_path):
    x = _sine(8000, 3).astype(np.float32)
    d = diagnose_source(from_array(x, 8000.0), [0])
    assert not d.tracker["clipped"]
    y = np.clip(_sine(8000, 3, amp=1.0), -0.6, 0.6)  # a flat top is still found
    assert diagnose_source(from_array(y, 8000.0), [0]).tracker["clipped"]


def test_a_valid_span_of_the_layout_is_long_enough(tmp_path):
    x = np.random.default_rng(0).standard_normal(int(1.55 * 8000)) * 1e-3
    r = runner.invoke(app, ["diagnose", str(_wav(tmp_path / "s.wav", x, 8000, "FLOAT"))])
    assert r.exit_code == 0, r.output[-2000:]


def test_without_a_tyre_or_speed_the_tracker_is_not_ready(tmp_path):
    t = np.arange(5 * 8000) / 8000
    x = sum(np.sin(2 * np.pi * 8.0 * k * t + k) for k in range(1, 60))
    x = x + np.random.default_rng(1).standard_normal(t.size)
    d = diagnose_source(from_array(x, 8000.0), [0])
    assert d.wheel is not None and abs(d.wheel.hz / 8.0 - 1) < 1e-3, d.wheel
    assert d.tracker["ready"] is False and d.tracker["band_hz"] is None


def test_out_never_replaces_a_users_file(tmp_path):
    wav = _wav(tmp_path / "r.wav", _sine(8000, 3), 8000, "PCM_16")
    out = tmp_path / "figs"
    out.mkdir()
    (out / "spectrum.png").write_bytes(b"mine")
    r = runner.invoke(app, ["diagnose", str(wav), "--out", str(out)])
    _one_line(r, "spectrum.png")
    assert (out / "spectrum.png").read_bytes() == b"mine"
    assert sorted(p.name for p in out.iterdir()) == ["spectrum.png"]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    subtype=st.sampled_from(["PCM_U8", "PCM_16", "PCM_24", "PCM_32", "FLOAT", "DOUBLE"]),
    channels=st.integers(1, 4),
    fs=st.sampled_from([200, 4000, 8000]),
    special=st.sampled_from([None, 0.0, 1.0, -1.0, 1e30, np.nan, np.inf]),
)
def test_fuzzed_wav_formats_end_in_exit_0_or_2(tmp_path_factory, subtype, channels, fs, special):
    x = np.random.default_rng(0).uniform(-0.5, 0.5, (int(2 * fs), channels))
    if special is not None:
        x[len(x) // 2, 0] = special
    path = tmp_path_factory.mktemp("w") / "f.wav"
    sf.write(path, x, fs, subtype=subtype)
    r = runner.invoke(app, ["diagnose", str(path), "--json"])
    assert r.exit_code in (0, 2), r.output[-2000:]
    if r.exit_code == 2:
        _one_line(r)


# ---- the launch environment: one rule for a rank variable --------------------------------

RANKS = [
    {"LOCAL_RANK": "1"},
    {"NODE_RANK": "1"},
    {"SLURM_NTASKS": "1", "SLURM_PROCID": "1", "SLURM_JOB_NAME": "job"},
    {"TORCHELASTIC_RUN_ID": "x", "RANK": "2", "WORLD_SIZE": "2"},
    {"LOCAL_RANK": "2", "WORLD_SIZE": "2"},
]


@pytest.mark.parametrize("env", RANKS, ids=[",".join(e) for e in RANKS])
def test_a_rank_outside_its_launcher_is_refused(env):
    with pytest.raises(InputError, match="no launcher started this process"):
        current_launch(env)


@pytest.mark.parametrize(
    "env",
    [{"LOCAL_RANK": "1"}, {"TORCHELASTIC_RUN_ID": "x", "RANK": "zz", "WORLD_SIZE": "2"},
     {"LOCAL_RANK": "1", "WORLD_SIZE": "2"}],
)  # fmt: skip
def test_train_under_a_stray_rank_exits_2_and_writes_nothing(env, tmp_path, monkeypatch):
    ds = write_tiny_dataset(tmp_path / "ds")
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    out = tmp_path / "run"
    r = runner.invoke(
        app, ["train", str(ds), "--model", "ordertrack", "--out", str(out), "--quiet"]
    )
    _one_line(r)
    assert not out.exists()


# ---- reproduce --stages and the estimator ------------------------------------------------


@pytest.mark.parametrize("stages", [",", " , ,", ""])
def test_reproduce_with_no_stage_named_is_refused(stages, tmp_path):
    r = runner.invoke(
        app, ["reproduce", "--profile", "quick", "--out", str(tmp_path / "r"), "--stages", stages]
    )
    _one_line(r, "--stages names no stage")
    assert not (tmp_path / "r").exists()


def test_the_estimator_refuses_labels_over_the_clis_limit():
    from brakedist.estimator import BrakeDistanceRegressor

    X = np.zeros((4, 3, 256), np.float32)
    with pytest.raises(InputError, match="at most 1000 ft"):
        BrakeDistanceRegressor(model="linear").fit(X, np.array([10.0, 20.0, 1e6, 30.0]))


def test_the_estimator_saves_to_a_folder_with_one_error(tmp_path):
    from brakedist.estimator import BrakeDistanceRegressor

    est = BrakeDistanceRegressor(model="linear")
    est.checkpoint_ = {}
    with pytest.raises(InputError, match="is a folder"):
        est.save(tmp_path)


# ---- diagnose never confirms what is not there ---------------------------------------------


def _clicks(fs: int, seconds: float, rate: float) -> np.ndarray:
    x = np.zeros(int(fs * seconds))
    x[(np.arange(0, seconds, 1 / rate) * fs).astype(int)] = 0.9
    return x


def _hum(fs: int, seconds: float) -> np.ndarray:
    t = np.arange(int(fs * seconds)) / fs
    x = sum(a * np.sin(2 * np.pi * f * t + f) for f, a in ((50, 0.3), (100, 0.1), (150, 0.05)))
    return x + 1e-4 * np.random.default_rng(2).standard_normal(t.size)


NO_COMB = {
    "pure 1 kHz tone at 44.1 kHz": (lambda: _sine(44100, 3), 44100),
    "pure 1 kHz tone, float64": (lambda: _sine(8000, 4), 8000),
    "50 Hz hum and harmonics": (lambda: _hum(8000, 4), 8000),
    "white noise": (lambda: np.random.default_rng(5).standard_normal(32_000) * 0.1, 8000),
}


@pytest.mark.parametrize("case", list(NO_COMB))
def test_no_comb_in_a_line_its_aliases_or_noise(case):
    make, fs = NO_COMB[case]
    x = make()
    x = x if "float64" in case else x.astype(np.float32)
    d = diagnose_source(from_array(x, float(fs)), [0])
    assert d.wheel is None, (case, d.wheel, d.combs[:3])


def test_no_comb_in_a_float32_tone_at_8_khz():
    """Its rounding error repeats every 8 samples: lines at every 1 kHz harmonic, some 150 dB
    under the tone, which no recording resolves (comb.DYNAMIC_RANGE_DB)."""
    d = diagnose_source(from_array(_sine(8000, 4).astype(np.float32), 8000.0), [0])
    assert d.wheel is None, (d.wheel, d.combs[:3])


def test_a_click_train_reads_its_own_rate_not_a_sub_multiple():
    d = diagnose_source(from_array(_clicks(8000, 4, 8.0), 8000.0), [0])
    assert d.wheel is not None and abs(d.wheel.hz / 8.0 - 1) < 1e-3, (d.wheel, d.combs[:4])


SPEEDS = [  # (option, value, consistent) for an 8 Hz comb on a 205/55R16 (about 56 km/h)
    ("--speed-kmh", "60", True),
    ("--speed-kmh", "100", False),
    ("--speed-kmh", "500", False),
    ("--gps-speed-kmh", "56", True),
    ("--gps-speed-kmh", "60", False),
]


@pytest.mark.parametrize(("opt", "value", "ok"), SPEEDS)
def test_a_stated_speed_can_disagree(opt, value, ok, tmp_path):
    import json

    wav = _wav(tmp_path / "c.wav", _clicks(8000, 4, 8.0), 8000, "FLOAT")
    r = runner.invoke(app, ["diagnose", str(wav), "--tyre", "205/55R16", opt, value, "--json"])
    assert r.exit_code == 0, r.output[-2000:]
    rep = json.loads(r.stdout)
    assert rep["speed"]["consistent"] is ok, rep["speed"]
    assert rep["tracker"]["ready"] is False or ok


def test_a_pure_tone_confirms_no_stated_speed(tmp_path):
    import json

    wav = _wav(tmp_path / "s.wav", _sine(44100, 3), 44100, "FLOAT")
    for speed in ("60", "500"):
        r = runner.invoke(
            app, ["diagnose", str(wav), "--tyre", "205/55R16", "--speed-kmh", speed, "--json"]
        )
        rep = json.loads(r.stdout)
        assert rep["comb_present"] is False and rep["speed"]["consistent"] is None, rep


def test_200_hz_with_a_tyre_alone_is_searched(tmp_path):
    x = np.random.default_rng(0).uniform(-0.5, 0.5, 4000)
    wav = _wav(tmp_path / "l.wav", x, 200, "FLOAT")
    r = runner.invoke(app, ["diagnose", str(wav), "--tyre", "205/55R16"])
    assert r.exit_code == 0, r.output[-2000:]


def test_two_speeds_are_one_line(tmp_path):
    wav = _wav(tmp_path / "s.wav", _sine(8000, 2), 8000, "FLOAT")
    r = runner.invoke(app, ["diagnose", str(wav), "--speed-kmh", "50", "--gps-speed-kmh", "50"])
    _one_line(r, "give one of")
