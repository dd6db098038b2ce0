"""Input guards, each on a crafted window (brakedist.data.guards)."""

from __future__ import annotations

import numpy as np
import pytest

from brakedist.data import guards
from brakedist.deploy.runtime import InputContract, WindowOnly
from brakedist.errors import InputError
from brakedist.sim.params import SensorParams

FS, L = 25_000.0, 6288


def _noise(n=1, seed=0, scale=0.02):
    """Windows of broadband noise with two tones, like a road: (n, 3, L) float32 in g."""
    rng = np.random.default_rng(seed)
    t = np.arange(L) / FS
    tone = 0.01 * np.sin(2 * np.pi * 300 * t) + 0.005 * np.sin(2 * np.pi * 700 * t)
    return (scale * rng.standard_normal((n, 3, L)) + tone).astype(np.float32)


def test_full_scale_is_the_simulated_sensors():
    assert guards.FULL_SCALE_G == SensorParams().full_scale_g


def test_clean_windows_have_no_signal_flags():
    assert guards.signal_flags(_noise(3)) == [[], [], []]


def test_nan_inf_clipped_and_flat_each_flagged():
    x = _noise(4)
    x[0, 1, 100] = np.nan
    x[1, 2, 5] = np.inf
    x[2, 0, 3000] = -500.0  # at the sensor's range
    x[3, 2, 1000 : 1000 + guards.FLAT_RUN] = 0.125  # stuck channel
    flags = guards.signal_flags(x)
    assert flags[0] == ["nonfinite"] and flags[1] == ["nonfinite"]
    assert flags[2] == ["clipped"]
    assert flags[3] == ["flat"]
    y = _noise(1)
    y[0, 0, 10] = 400.0  # large but inside the range
    y[0, 1, 0 : guards.FLAT_RUN - 1] = 0.0  # one sample short of a flat line
    assert guards.signal_flags(y) == [[]]


def test_rate_close_and_rational_is_resampled_far_is_refused():
    assert guards.rate_ratio(25_000.0, FS) is None
    assert guards.rate_ratio(25_600.0, FS) == (125, 128)
    assert guards.rate_ratio(24_000.0, FS) == (25, 24)
    with pytest.raises(InputError, match="within 10%"):
        guards.rate_ratio(44_100.0, FS)
    with pytest.raises(InputError, match="no ratio"):
        guards.rate_ratio(25_001.37, FS)


def test_resampled_tone_matches_the_tone_at_the_models_rate():
    t_in = np.arange(int(0.3 * 25_600)) / 25_600
    sig = np.stack([np.sin(2 * np.pi * 300 * t_in)] * 3, axis=1).astype(np.float32)
    out, flagged = guards.resample(sig, 25_600.0, FS)
    assert flagged and abs(out.shape[0] - 0.3 * FS) <= 1
    t_out = np.arange(out.shape[0]) / FS
    core = slice(200, -200)  # away from the filter's edges
    assert np.max(np.abs(out[core, 0] - np.sin(2 * np.pi * 300 * t_out[core]))) < 1e-2
    same, flagged = guards.resample(sig, FS, FS)
    assert not flagged and same is sig


def _reference(seed=0):
    x = _noise(40, seed=seed)
    spec = guards.log_spectrum(x, FS)
    sess = np.repeat(np.arange(8), 5)
    cal = guards.log_spectrum(_noise(20, seed=seed + 1), FS)
    return guards.fit_reference(spec, sess, cal, FS, L)


def test_spectral_guard_flags_a_sine_sweep_not_more_of_the_same():
    ref = _reference()
    cal = {"ood": ref, "label_range_ft": [10.0, 40.0]}
    same = _noise(10, seed=7)
    assert guards.window_flags(same, np.full(10, 20.0), cal, FS) == [[]] * 10
    t = np.arange(L) / FS
    sweep = 0.02 * np.sin(2 * np.pi * (100 * t + 0.5 * 4900 / t[-1] * t**2))
    x = np.tile(sweep, (1, 3, 1)) + 1e-3 * np.random.default_rng(1).standard_normal((1, 3, L))
    assert guards.window_flags(x.astype(np.float32), np.array([20.0]), cal, FS) == [
        ["ood_spectrum"]
    ]


def test_prediction_outside_the_trained_labels_and_resampling_are_flagged():
    cal = {"label_range_ft": [10.0, 40.0]}
    flags = guards.window_flags(_noise(3), np.array([9.0, 20.0, 41.0]), cal, FS, resampled=True)
    assert flags == [["ood_label", "resampled"], ["resampled"], ["ood_label", "resampled"]]


@pytest.mark.slow
def test_fresh_sessions_of_the_car_pass_the_spectral_guard(tmp_path):
    """The reference from one simulated set; a fresh set of the same car gets no flag."""
    from brakedist.data.dataset import load_dataset
    from brakedist.data.windows import build_windows, gather
    from brakedist.sim import ProtocolConfig, simulate_dataset

    def spectra(seed, n):
        cfg = ProtocolConfig(seed=seed, car_seed=0, sessions_per_surface=n)
        ds = load_dataset(simulate_dataset(tmp_path / f"s{seed}", cfg, progress=False))
        t = build_windows(ds, range(ds.n_sessions), L)
        return guards.log_spectrum(gather(ds, t), FS), t.session, gather(ds, t)

    tr, tr_s, _ = spectra(0, 4)
    cal, _, _ = spectra(11, 3)
    ref = guards.fit_reference(tr, tr_s, cal, FS, L)
    _, _, x = spectra(12, 2)
    flags = guards.window_flags(x, None, {"ood": ref}, FS)
    assert sum("ood_spectrum" in f for f in flags) == 0, len(flags)


class _StandIn(WindowOnly):
    """A Predictor (brakedist.deploy.runtime's interface): 20 ft plus a window's az mean."""

    def __init__(self, calibration):
        self.contract = InputContract(FS, L, "stand-in")
        self.calibration = calibration

    def predict(self, x):
        return 20.0 + np.asarray(x, np.float64)[:, 2, :].mean(axis=1)


def test_predict_file_resamples_a_close_rate_and_annotates_each_window(tmp_path):
    from brakedist.deploy.runtime import predict_file
    from brakedist.stats.conformal import fit_calibration

    rate = 25_600.0
    n = int(0.9 * rate)
    t = np.arange(n) / rate
    x = (0.01 * np.random.default_rng(0).standard_normal((n, 3))).astype(np.float32)
    path = tmp_path / "s.csv"
    path.write_text(
        "time_s,ax_g,ay_g,az_g\n"
        + "".join(f"{ti:.9f},{a:.7g},{b:.7g},{c:.7g}\n" for ti, (a, b, c) in zip(t, x, strict=True))
    )
    ses = np.repeat(np.arange(40), 3)
    cal = fit_calibration(
        np.abs(np.random.default_rng(1).standard_normal(ses.size)),
        ses,
        np.where(ses < 20, "asphalt", "concrete"),
        (0.0, 100.0),
    ).to_dict()
    res = predict_file(_StandIn(cal), path, surface="asphalt")
    w = res["windows"]
    assert len(w) == (int(0.9 * FS) - L) // (L // 2) + 1
    assert [v["start"] for v in w[:2]] == [0, round(L // 2 * rate / FS)]  # rows of the file
    assert all(v["flags"] == ["resampled"] for v in w)
    lo, hi = w[0]["interval_ft"]["90"]
    half = cal["half_width_ft"]["asphalt"]["90"] * 1.5  # resampled: widened
    assert hi - lo == pytest.approx(2 * half, abs=2e-3)


def test_welch_equals_scipys():
    """The guard's NumPy Welch is scipy.signal.welch with the same segment (what the
    calibration references were computed with before), for window lengths that do and do
    not fit a whole number of half-overlapping segments."""
    from scipy.signal import welch

    rng = np.random.default_rng(3)
    for length in (1024, 6288, 10_000):
        x = (rng.normal(0, 0.01, (2, 3, length)) + 0.003).astype(np.float32)
        _, want = welch(x, fs=FS, nperseg=guards.WELCH_SEGMENT, axis=-1)
        got = guards._welch(x, FS)
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=2e-5, atol=0)
