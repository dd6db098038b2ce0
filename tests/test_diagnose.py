"""``brakedist diagnose``: the wheel-rate comb found without training, and refused input.

Simulated sessions of known speed give the exact wheel rate (v / (2 pi r) on the simulated
tyre); white noise and a spectrum of unrelated lines must give none; bad input is one line
on stderr and exit 2; the real in-cabin recordings of ``../shared/real/`` are checked against
their stated conditions where they are present.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from typer.testing import CliRunner

from brakedist.cli import app
from brakedist.diagnose import (
    diagnose,
    diagnose_source,
    from_array,
    parse_tyre,
    select_channels,
)
from brakedist.diagnose.tyre import true_speed_range_mps
from brakedist.errors import InputError
from brakedist.sim import ProtocolConfig, load_params, plan_sessions, simulate_session
from brakedist.sim.profiles import profile_path
from brakedist.sim.protocol import make_vehicle
from brakedist.units import MPH

runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]
REAL = next(
    (p for p in (Path("/work/shared/real"), REPO.parent / "shared" / "real") if p.is_dir()), None
)
VOLVO = "noisex92_volvo340_120kmh.wav"
ISO = "iso532-1_ts15_vehicle_interior_40kmh.wav"


def _real(name: str) -> Path:
    if REAL is None or not (REAL / name).is_file():
        pytest.skip(f"{name} is not here: the real recordings live in ../shared/real/")
    return REAL / name


@pytest.fixture(scope="module")
def sessions():
    """Three simulated sessions: (valid span in g, fs, true wheel rate over that span, Hz).

    A 4-5 s valid span (the protocol's own choice of what to record), and the speed channel
    on, whose ``valid_speed_mps`` is the true speed's median over exactly that span (the
    driver's wander included). On the bright profile (the tyre's own tones, the cabin family
    off): the search's mechanism, not one cabin's draw (on the family's faint default car's
    short spans the search can pick the wheelbase ripple, flagged as such: docs/evidence.md).
    """
    cfg = ProtocolConfig(
        sessions_per_surface=3,
        speeds_mph=(15.0, 20.0, 25.0),
        valid_span_s=(4.0, 5.0),
        duration_s=(12.0, 15.0),
        speed_channel=True,
        seed=11,
    )
    params = load_params(profile_path("bright"))
    car = make_vehicle(cfg, params)
    plans = plan_sessions(cfg)
    circ = 2 * np.pi * params.tire.rolling_radius_m
    out = []
    for p, v_mph in zip((plans[0], plans[3], plans[5]), (13.5, 20.0, 26.0), strict=True):
        s = simulate_session(p, cfg, params, car, exact_speed_mps=v_mph * MPH)
        x = s.signal_g[s.valid_start : s.valid_stop]
        out.append((p.surface, x, cfg.sample_rate, s.extras["valid_speed_mps"] / circ))
    return out


def test_simulated_wheel_rate_within_half_a_percent(sessions):
    circ = 2 * np.pi * load_params(profile_path("bright")).tire.rolling_radius_m
    for surface, x, fs, truth in sessions:
        d = diagnose_source(from_array(x, fs), [0, 1, 2], speed_mps=truth * circ)
        assert d.wheel is not None, surface
        assert abs(d.wheel.hz / truth - 1) < 0.005, (surface, d.wheel.hz, truth)
        # The simulated tyre's comb lies in the tracker's band: it shows there.
        assert d.tracker["comb_score"] >= 3, d.tracker


def test_white_noise_has_no_comb():
    x = np.random.default_rng(3).standard_normal((250_000, 3)) * 1e-3
    d = diagnose_source(from_array(x, 25_000.0), [0, 1, 2])
    assert d.wheel is None and d.to_dict()["wheel_rate"] is None
    assert d.to_dict()["comb_present"] is False and d.wheel_score < 5


def test_unrelated_lines_and_a_resonance_are_no_comb():
    fs, n = 25_000.0, 250_000
    rng = np.random.default_rng(4)
    t = np.arange(n) / fs
    # Brown-ish noise through a 62 Hz resonance, plus strong lines at unrelated frequencies
    # (a cavity mode, an engine order, a whine): no set of them is a comb of many harmonics.
    from scipy.signal import lfilter

    w = 2 * np.pi * 62 / fs
    x = lfilter([1.0], [1, -2 * 0.995 * np.cos(w), 0.995**2], rng.standard_normal(n)) * 1e-3
    for f, a in ((215.0, 0.5), (51.7, 0.3), (733.1, 0.2), (1391.9, 0.1), (97.3, 0.2)):
        x += a * np.sin(2 * np.pi * f * t + rng.uniform(0, 6))
    d = diagnose_source(from_array(x, fs), [0])
    assert d.wheel is None, (d.wheel, d.combs[:3])


def test_tyre_codes():
    t = parse_tyre("175/70R13")
    assert t.diameter_m == pytest.approx(0.575, abs=1e-3)  # PROVENANCE.md: 575 mm
    assert t.circumference_m == pytest.approx(1.806, abs=2e-3)
    assert parse_tyre("P235/50 R17 95V").diameter_m == pytest.approx(0.6668, abs=1e-3)
    for bad in ("17/70", "abc", "175/70R99", ""):
        with pytest.raises(InputError):
            parse_tyre(bad)
    lo, hi = true_speed_range_mps(120 / 3.6)
    assert lo * 3.6 == pytest.approx((120 - 4) / 1.1) and hi * 3.6 == pytest.approx(120)


def test_cli_on_a_simulated_wav(sessions, tmp_path):
    _, x, fs, truth = sessions[1]
    wav = tmp_path / "s.wav"
    sf.write(wav, x.astype(np.float32), int(fs), subtype="FLOAT")
    r = runner.invoke(app, ["diagnose", str(wav), "--json", "--out", str(tmp_path / "f")])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    assert rep["recording"]["channels"] == ["ax_g", "ay_g", "az_g"]
    assert abs(rep["wheel_rate"]["hz"] / truth - 1) < 0.005
    assert {Path(p).name for p in rep["figures"]} == {
        "spectrum.png",
        "band_scores.png",
        "rate_search.png",
    }
    assert all(Path(p).stat().st_size > 1000 for p in rep["figures"])


def test_vertical_axis_alone_finds_the_wheel(sessions):
    """The front/rear wheelbase ripple (v / 2.85 m, slower than the wheel) is recognised as a
    ripple and divided out: the vertical axis alone still gives the wheel."""
    _, x, fs, truth = sessions[1]
    src = from_array(x, fs)
    d = diagnose_source(src, select_channels(src, "z"))
    assert d.channels == ["az_g"]
    assert abs(d.wheel.hz / truth - 1) < 0.005, (d.wheel.hz, truth, 2.85 / 2.03 * d.wheel.hz)


def test_on_a_short_span_the_slower_comb_at_a_wheelbase_ratio_is_the_ripple():
    """A protocol span of 2.6 s on the faint default car: the search finds the front/rear
    ripple (v / 2.85 m) and the wheel (v / 2.03 m); the span's 0.8 Hz bins are too coarse for
    the ripple test, so the rule by rate (step 4c) marks the slower one and picks the wheel."""
    from brakedist.diagnose import comb

    cfg = ProtocolConfig(seed=0, speed_channel=True)
    params = load_params()
    s = simulate_session(plan_sessions(cfg)[0], cfg, params, make_vehicle(cfg, params))
    x = s.signal_g[s.valid_start : s.valid_stop]
    v = s.extras["valid_speed_mps"]
    wheel = v / (2 * np.pi * params.tire.rolling_radius_m)
    ripple = v / params.vehicle.wheelbase_m
    d = diagnose_source(from_array(x, cfg.sample_rate), [0, 1, 2])
    assert abs(d.wheel.hz / wheel - 1) < 0.005, (d.wheel.hz, wheel)
    marked = [c for c in d.combs if c.of and c.of.startswith(comb.WHEELBASE)]
    assert marked and abs(marked[0].rate_hz / ripple - 1) < 0.005, d.combs[:4]


def test_a_short_span_that_may_be_the_ripple_is_flagged_and_not_called_ready():
    """A 3.5 s span of the faint default car (seed 0, 12 a surface, the third session)
    where the search finds only the ripple (v / 2.85 m): too short for the ripple test (it
    needs 12 / rate seconds) and no faster comb to judge it by rate, so the report cautions,
    and the
    tracker is not called ready on it with a tyre alone; a true speed refutes it and says
    that its rate sits at a wheelbase ripple's ratio."""
    from brakedist.diagnose import comb
    from brakedist.diagnose.render import text_report

    cfg = ProtocolConfig(seed=0, speed_channel=True, sessions_per_surface=12)
    params = load_params()
    s = simulate_session(plan_sessions(cfg)[2], cfg, params, make_vehicle(cfg, params))
    x = s.signal_g[s.valid_start : s.valid_stop]
    v = s.extras["valid_speed_mps"]
    ripple = v / params.vehicle.wheelbase_m
    tyre = parse_tyre("225/45R17")  # about the simulated tyre's 0.323 m rolling radius
    d = diagnose_source(from_array(x, cfg.sample_rate), [0, 1, 2], tyre=tyre)
    assert abs(d.wheel.hz / ripple - 1) < 0.005, (d.wheel.hz, ripple)
    rp = d.ripple
    assert rp["may_be_wheelbase_ripple"] and rp["test_runs"] is False
    assert rp["span_needed_s"] == pytest.approx(12 / d.wheel.hz, abs=0.006)
    assert rp["span_needed_s"] > d.duration_s
    assert d.tracker["ready"] is False and d.tracker["comb_score"] >= comb.Z_BAND
    assert any(ln.startswith("caution:") for ln in text_report(d))
    # The tread line's orders are the picked rate's, and it says so.
    assert d.tread["read_at_a_rate_that_may_be_the_ripple"] is True
    (tread,) = [ln for ln in text_report(d) if ln.startswith("tread-pitch comb")]
    assert tread.endswith("(orders of the picked rate, which may be the wheelbase ripple's)")
    g = diagnose_source(
        from_array(x, cfg.sample_rate), [0, 1, 2], tyre=tyre, speed_mps=v, speed_is_true=True
    )
    assert g.speed["consistent"] is False
    lo, hi = g.speed["rate_over_stated_wheel_rate"]
    assert comb.RIPPLE_RATIO[0] < lo < hi < comb.RIPPLE_RATIO[1]
    assert any("where a wheelbase ripple's would be" in ln for ln in text_report(g))


def test_a_span_long_enough_for_the_ripple_test_carries_no_caution(sessions):
    """The bright car's 4-5 s spans at 20 and 26 mph resolve the ripple test at their wheel
    rate: no caution, and the tracker is ready with the tyre."""

    for _, x, fs, truth in sessions[1:]:
        d = diagnose_source(from_array(x, fs), [0, 1, 2], tyre=parse_tyre("225/45R17"))
        assert abs(d.wheel.hz / truth - 1) < 0.005
        assert d.tread["read_at_a_rate_that_may_be_the_ripple"] is False
        assert d.ripple["test_runs"] and not d.ripple["may_be_wheelbase_ripple"], d.ripple
        assert d.tracker["ready"], d.tracker


def _wav(path: Path, x: np.ndarray, fs: int, subtype: str = "PCM_16") -> Path:
    sf.write(path, x, fs, subtype=subtype)
    return path


BAD = {
    "zero-length WAV": (lambda p: _wav(p, np.zeros((0, 1)), 8000), [], "no samples"),
    "silent channel": (lambda p: _wav(p, np.zeros(5 * 8000), 8000), [], "silent"),
    "sample rate too low": (
        lambda p: _wav(p, np.random.default_rng(0).uniform(-0.5, 0.5, 2000), 10),
        [],
        "sample rate 10 Hz",
    ),
    "tyre code": (
        lambda p: _wav(p, np.random.default_rng(0).uniform(-0.5, 0.5, 40_000), 8000),
        ["--tyre", "175-70-13"],
        "does not parse",
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_line_and_exit_2(case, tmp_path):
    make, extra, words = BAD[case]
    path = make(tmp_path / "r.wav")
    r = runner.invoke(app, ["diagnose", str(path), *extra])
    assert r.exit_code == 2, (case, r.output)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and words in lines[0], lines
    assert r.stdout == ""


def test_silent_channel_among_live_ones(tmp_path):
    x = np.random.default_rng(1).uniform(-0.3, 0.3, (40_000, 2))
    x[:, 1] = 0
    path = _wav(tmp_path / "two.wav", x, 8000)
    r = runner.invoke(app, ["diagnose", str(path), "--channel", "1"])
    assert r.exit_code == 2 and "ch1 is silent" in r.stderr


def test_volvo_120kmh_on_its_tyre():
    path = _real(VOLVO)
    r = runner.invoke(app, ["diagnose", str(path), "--tyre", "175/70R13", "--json"])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    # 120 km/h shown: the true speed is (120 - 4) / 1.1 to 120 km/h (UN ECE R39), on a
    # rolling circumference 2-3 % under the unloaded 1.806 m.
    lo, hi = true_speed_range_mps(120 / 3.6)
    circ = parse_tyre("175/70R13").rolling_circumference_m()
    f = rep["wheel_rate"]["hz"]
    assert lo / circ[1] <= f <= hi / circ[0], f
    assert rep["speed"]["implied_kmh"][0] <= 120
    scored = [b for b in rep["bands"] if b["score"] is not None]
    assert len(scored) >= 6 and max(b["score"] for b in scored) >= 3


def test_iso_40kmh_wheel_rate_and_unknown_tyre():
    d = diagnose(_real(ISO))
    assert d.wheel is not None and 5.0 <= d.wheel.hz <= 5.8, d.wheel
    assert d.to_dict()["speed"]["tyre"] == "unknown" and "implied_kmh" not in d.speed
