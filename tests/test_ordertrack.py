"""The order tracker, the fresh-set protocol, the car seed and the bootstrap."""

from __future__ import annotations

import dataclasses
import json
from typing import NamedTuple

import numpy as np
import pytest

from brakedist.errors import InputError
from brakedist.models.contract import WindowMeta
from brakedist.models.ordertrack import MPH, OrderTracker

FS = 25_000.0
L = 6288
HZ_PER_MPS = 33.0  # a 67-pitch comb on a 2.03 m tyre, as the simulator's tyre


def _car(rng: np.random.Generator, n_harm: int = 40):
    """A synthetic 'car': harmonic amplitudes of its wheel-order comb (fixed per car)."""
    return rng.uniform(0.2, 1.0, size=n_harm) * np.exp(-np.arange(n_harm) / 25)


def _window(rng, v, amps, surface, quiet_asphalt=False):
    """One window: a comb at multiples of v / 2.03 m around the pitch tone, a fixed line at
    215 Hz (the cavity mode), concrete's tining tone at v / 12.7 mm, and white noise.
    ``quiet_asphalt``: asphalt windows have no comb, only noise whose level grows with v."""
    t = np.arange(L) / FS
    f_wheel = v / 2.03
    x = np.zeros(L)
    if quiet_asphalt and surface == "asphalt":
        x = rng.normal(0, 1e-4 * v**2, L)
        return np.stack([x, 0.5 * x + rng.normal(0, 5e-4, L), 0.3 * x + rng.normal(0, 5e-4, L)])
    base = int(HZ_PER_MPS * 2.03) - len(amps) // 2  # orders around the pitch tone
    for i, a in enumerate(amps):
        x += a * np.sin(2 * np.pi * (base + i) * f_wheel * t + rng.uniform(0, 2 * np.pi))
    x += 2.0 * np.sin(2 * np.pi * 215.0 * t + rng.uniform(0, 2 * np.pi))
    if surface == "concrete":
        x += 1.5 * np.sin(2 * np.pi * v / 0.0127 * t + rng.uniform(0, 2 * np.pi))
    x = x * 1e-3 + rng.normal(0, 5e-4 if surface == "asphalt" else 1.5e-3, L)
    return np.stack([x, 0.5 * x + rng.normal(0, 5e-4, L), 0.3 * x + rng.normal(0, 5e-4, L)])


def _distance_ft(v, surface):
    mu = 0.8 if surface == "asphalt" else 0.86
    return (v * 0.2 + v * v / (2 * mu * 9.80665)) / 0.3048


class Sessions(NamedTuple):
    """Synthetic windows, one row each, with their labels and metadata."""

    X: np.ndarray  # (n, 3, L) float32, g
    y: np.ndarray  # (n,) braking distance, ft
    groups: np.ndarray  # (n,) session id
    surface: np.ndarray  # (n,) "asphalt" or "concrete"
    nominal_mps: np.ndarray  # (n,) the session's nominal speed, m/s (a weak label)
    true_mps: np.ndarray  # (n,) its exact speed, m/s (scoring only)

    def meta(self) -> WindowMeta:
        """What a tracker fits on: groups, surface and the nominal speed."""
        return WindowMeta(
            groups=self.groups, surface=self.surface, speed_mph=self.nominal_mps / MPH
        )


class Fitted(NamedTuple):
    """The module's tracker, fitted on ``train``; ``test`` is another set of the same car."""

    tracker: OrderTracker
    train: Sessions
    test: Sessions


def _sessions(rng, amps, n_per, windows=4, quiet_asphalt=False) -> Sessions:
    X, y, g, s, vnom, vtrue = [], [], [], [], [], []
    sid = 0
    for surface in ("asphalt", "concrete"):
        for j in range(n_per):
            nominal = (15.0, 20.0, 25.0)[j % 3]
            v = (nominal + rng.uniform(-2, 2)) * MPH
            for _ in range(windows):
                X.append(_window(rng, v, amps, surface, quiet_asphalt))
                y.append(_distance_ft(v, surface))
                g.append(sid)
                s.append(surface)
                vnom.append(nominal * MPH)
                vtrue.append(v)
            sid += 1
    return Sessions(
        np.asarray(X, np.float32),
        np.asarray(y),
        np.asarray(g),
        np.asarray(s),
        np.asarray(vnom),
        np.asarray(vtrue),
    )


@pytest.fixture(scope="module")
def fitted() -> Fitted:
    rng = np.random.default_rng(0)
    amps = _car(rng)
    train = _sessions(rng, amps, 18)
    test = _sessions(rng, amps, 9, windows=2)
    return Fitted(OrderTracker(FS).fit(train.X, train.y, train.meta()), train, test)


def test_reads_the_exact_speed_from_a_speed_scaled_comb(fitted):
    """Speeds of unseen windows come back far better than the +-2 mph nominal class."""
    tracker, test = fitted.tracker, fitted.test
    det = tracker.predict_details(test.X)
    assert np.all(det["surface"] == test.surface)
    err = np.abs(det["speed_mps"] - test.true_mps) / MPH
    nominal_rmse = np.sqrt(np.mean((test.nominal_mps - test.true_mps) ** 2)) / MPH
    # The scale is pinned by the nominal column (18 sessions a surface: a few tenths of a
    # mph of gauge error); the shape of the comb pins each window's speed within that.
    assert np.median(err) < 0.5, np.median(err)
    assert np.median(err) < nominal_rmse / 2.5, (np.median(err), nominal_rmse)
    # d = a v + b v^2 is the label's own form here, so the distance follows the speed.
    assert np.mean(np.abs(det["distance_ft"] - test.y)) < 0.6


def test_relative_speeds_are_exact_whatever_the_gauge(fitted):
    """Shifts along log-frequency are exact: estimated / true speed is one factor per surface."""
    tracker, test = fitted.tracker, fitted.test
    log_ratio = np.log(tracker.predict_details(test.X)["speed_mps"] / test.true_mps)
    for surface in ("asphalt", "concrete"):
        r = log_ratio[test.surface == surface]
        dev = np.abs(r - np.median(r))
        # Most windows sit within 0.3 % (~0.06 mph at 20 mph) of one common factor; the
        # synthetic comb's equal line spacing lets a few lock one order off.
        assert np.mean(dev < 0.003) >= 0.8, np.sort(dev)


def test_scale_is_pinned_by_the_nominal_columns_flat_band(fitted):
    """The speed scale is pinned by the nominal column: this fixture's drivers spread evenly
    over +-2 mph, so the fitted error shape is flat, the stated standard error is well under
    the column mean's (``std / sqrt(n)``), and the read speeds really are on the true scale
    within it."""
    tracker, train, test = fitted
    ids = np.unique(train.groups, return_index=True)[1]
    dev = np.log(train.nominal_mps[ids] / train.true_mps[ids])
    mean_se = np.std(dev, ddof=1) / np.sqrt(ids.size)
    assert tracker.fit_report.scale_fit["beta"] >= 8, tracker.fit_report.scale_fit
    assert tracker.scale_se < 0.7 * mean_se, (tracker.scale_se, mean_se)
    common = np.median(np.log(tracker.predict_details(test.X)["speed_mps"] / test.true_mps))
    assert abs(common) < 3 * tracker.scale_se, (common, tracker.scale_se)


def test_speed_scale_splits_a_common_factor_from_the_rest(monkeypatch):
    """``speed_scale``: 3 % too fast everywhere is a +2.96 % scale error and nothing else."""
    from brakedist.experiments import speed

    vt = np.array([6.0, 8.0, 9.0, 11.0])
    monkeypatch.setattr(speed, "true_speeds", lambda ds, table: vt)
    out = speed.speed_scale(None, None, vt * 1.03)
    assert out["speed_scale_error_pct"] == pytest.approx(100 * np.log(1.03))
    assert out["speed_rmse_rescaled_mph"] == pytest.approx(0.0, abs=1e-12)
    noisy = vt * 1.03 + np.array([0.1, -0.1, 0.1, -0.1])
    assert speed.speed_scale(None, None, noisy)["speed_rmse_rescaled_mph"] > 0.1


def test_speed_scale_is_fitted_on_the_fine_speeds_only(monkeypatch):
    """A window on the coarse speed (``fallback``) does not carry the pinned scale: one wild
    coarse speed must not move the common factor, but its error stays in the RMSE."""
    from brakedist.experiments import speed

    vt = np.array([6.0, 8.0, 9.0, 11.0, 7.0])
    monkeypatch.setattr(speed, "true_speeds", lambda ds, table: vt)
    est = vt * 1.02
    est[4] = vt[4] * 1.8  # a wild coarse speed
    trusted = np.array([True, True, True, True, False])
    out = speed.speed_scale(None, None, est, trusted)
    assert out["speed_scale_error_pct"] == pytest.approx(100 * np.log(1.02))
    assert out["speed_rmse_rescaled_mph"] > 1.0  # the wild window, rescaled, is still off
    assert speed.speed_scale(None, None, est)["speed_scale_error_pct"] > 10
    assert speed.speed_scale(None, None, est, np.zeros(5, bool)) is None


def test_the_fft_shift_scores_equal_the_direct_sum_at_every_shift():
    """Every shift's correlation by FFT equals the shift-by-shift sum, including shifts where
    the template leaves the grid (-1e6) and more rows than one FFT chunk."""
    from brakedist.models.ordertrack.logspec import best_shift, shift_scores

    rng = np.random.default_rng(3)
    S = rng.standard_normal((70, 3, 900)).astype(np.float32)
    T = rng.standard_normal((3, 900)).astype(np.float32)
    band = (300, 700)
    fft = shift_scores(S, T, -260, 320, band)
    direct = shift_scores(S, T, -260, 320, band, method="direct")
    assert (fft == -1e6).sum() == (direct == -1e6).sum() > 0  # k > 300 or k < -200 leave it
    np.testing.assert_allclose(fft, direct, rtol=1e-4, atol=1e-5)
    # A row that is the template moved by 17 bins peaks at 17 either way.
    moved = np.roll(T, 17, axis=-1)[None]
    assert best_shift(moved, T, -40, 40, band)[0][0] == pytest.approx(17, abs=0.01)
    with pytest.raises(ValueError, match="method"):
        shift_scores(S, T, 0, 1, band, method="loop")


def test_falls_back_to_the_coarse_speed_where_the_tones_are_gone():
    """No rolling tone on asphalt: its fine speed loses out of session, the coarse one is
    used and flagged; concrete keeps its order tracking."""
    rng = np.random.default_rng(2)
    amps = _car(rng)
    train = _sessions(rng, amps, 12, windows=3, quiet_asphalt=True)
    tracker = OrderTracker(FS).fit(train.X, train.y, train.meta())
    assert tracker.state.use_coarse.tolist() == [True, False]  # asphalt, concrete
    test = _sessions(rng, amps, 6, windows=2, quiet_asphalt=True)
    Xt, yt, st = test.X, test.y, test.surface
    det = tracker.predict_details(Xt)
    assert det["fallback"][st == "asphalt"].all() and not det["fallback"][st == "concrete"].any()
    np.testing.assert_array_equal(
        det["speed_mps"][st == "asphalt"], det["coarse_speed_mps"][st == "asphalt"]
    )
    # The fallback still reads the speed from the noise level, better than a constant.
    m = st == "asphalt"
    assert np.mean(np.abs(det["distance_ft"][m] - yt[m])) < np.mean(np.abs(yt[m] - yt[m].mean()))


def test_save_load_predicts_identically_and_never_unpickles(fitted, tmp_path):
    tracker, X = fitted.tracker, fitted.test.X
    path = tmp_path / "m.npz"
    tracker.save(path)
    again = OrderTracker.load(path)
    np.testing.assert_array_equal(again.predict(X), tracker.predict(X))
    # An .npz holding an object array needs pickle to load: it is refused, not run.
    bad = tmp_path / "bad.npz"
    np.savez(bad, meta=np.array([{"x": 1}], dtype=object))
    with pytest.raises(InputError, match="not an ordertrack model"):
        OrderTracker.load(bad)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError):
        OrderTracker.load(tmp_path / "junk.npz")


def test_one_session_per_surface_is_refused():
    rng = np.random.default_rng(1)
    X = rng.normal(0, 1e-3, (4, 3, L)).astype(np.float32)
    with pytest.raises(InputError, match="at least two training sessions"):
        OrderTracker(FS).fit(
            X,
            np.ones(4),
            WindowMeta(
                groups=np.array([0, 0, 1, 1]),
                surface=np.array(["asphalt"] * 2 + ["concrete"] * 2),
                speed_mph=np.full(4, 20.0),
            ),
        )


def test_calibration_reads_data_entry_columns_only(tiny_dataset):
    """The fitted state is the same with truth.csv loaded or not: truth never enters."""
    from brakedist.data import build_windows, load_dataset
    from brakedist.models.contract import fit_windows

    ds = load_dataset(tiny_dataset)
    table = build_windows(ds, range(ds.n_sessions), L)
    with_truth = fit_windows("ordertrack", ds, table)
    assert ds.truth
    ds.truth = None
    without = fit_windows("ordertrack", ds, table)
    same = without.state.to_arrays()
    for k, v in with_truth.state.to_arrays().items():
        np.testing.assert_array_equal(v, same[k], err_msg=k)
    # Settings reach the tracker (the many-cars check fits the plain fallback rule so).
    from brakedist.models.ordertrack.config import OrderTrackConfig

    assert (
        fit_windows(
            "ordertrack", ds, table, config=OrderTrackConfig(fallback_z=0.0)
        ).config.fallback_z
        == 0.0
    )
    assert with_truth.config.fallback_z == OrderTrackConfig().fallback_z == 2.0


def test_car_seed_keeps_the_car_and_changes_the_sessions():
    from brakedist.sim.params import SimParams
    from brakedist.sim.plan import ProtocolConfig
    from brakedist.sim.protocol import make_vehicle, session_seeds

    p = SimParams()
    default_car = make_vehicle(ProtocolConfig(seed=0), p).pitch_seq
    fresh = ProtocolConfig(seed=7, car_seed=0)
    np.testing.assert_array_equal(make_vehicle(fresh, p).pitch_seq, default_car)
    assert not np.array_equal(make_vehicle(ProtocolConfig(seed=7), p).pitch_seq, default_car)
    a = session_seeds(ProtocolConfig(seed=0), 0)[0].generate_state(4)
    b = session_seeds(fresh, 0)[0].generate_state(4)
    assert not np.array_equal(a, b)


def test_fresh_set_takes_another_seed_and_the_same_car(tmp_path):
    from brakedist.experiments.fresh import fresh_config
    from brakedist.experiments.profiles import get_profile

    prof = get_profile("quick")
    data = tmp_path / "d"
    data.mkdir()
    protocol = {"sessions_per_surface": 5, "seed": 3, "car_seed": None, "speeds_mph": [15.0]}
    (data / "simulation.json").write_text(json.dumps({"protocol": protocol}))
    cfg = fresh_config(data, prof, 3, None)
    assert cfg.seed == 1003 and cfg.car_seed == 3
    assert cfg.sessions_per_surface == prof.fresh_sessions_per_surface
    with pytest.raises(InputError, match="must differ"):
        fresh_config(data, prof, 3, 3)
    assert fresh_config(tmp_path, prof, 3, None) is None  # not simulated here: no fresh set


def test_bootstrap_interval_brackets_the_estimate_and_resamples_sessions():
    from brakedist.stats.bootstrap import bootstrap

    rng = np.random.default_rng(0)
    session = np.repeat(np.arange(40), 10)
    oracle = rng.uniform(0, 2, size=session.size)
    model = oracle * 1.2
    r = bootstrap(np.stack([model, model]), oracle, session)
    assert r["mae_ci"][0] < r["mae_ft"] < r["mae_ci"][1]
    assert r["ratio_to_oracle"] == pytest.approx(1.2)
    assert r["ratio_ci"] == pytest.approx([1.2, 1.2])  # a fixed ratio in every session
    # Windows of one session move together: with one session the interval collapses.
    one = bootstrap(model[:10], oracle[:10], session[:10])
    assert one["mae_ci"][0] == pytest.approx(one["mae_ci"][1])


def test_another_tyre_is_flagged_and_takes_the_coarse_speed(fitted):
    """A comb of other orders (a tyre with 8 % fewer pitches) matches the learned template
    worse than the training sessions did out of session: those windows are flagged ``ood``
    and use the coarse speed. The tracker's own car is flagged at about the quantile."""
    tracker, X = fitted.tracker, fitted.test.X
    own = tracker.predict_details(X)
    rng = np.random.default_rng(5)
    amps = _car(rng)
    other = []
    t = np.arange(L) / FS
    base = int(HZ_PER_MPS * 2.03) - len(amps) // 2
    for v in rng.uniform(15, 25, 40) * MPH:
        w = _window(rng, v, np.zeros_like(amps), "concrete")  # the fixed line, tining, noise
        # Its comb: the same line amplitudes at 0.92x the orders.
        comb = sum(
            a * np.sin(2 * np.pi * 0.92 * (base + i) * v / 2.03 * t + rng.uniform(0, 2 * np.pi))
            for i, a in enumerate(amps)
        )
        other.append(w + 1e-3 * comb * np.array([[1.0], [0.5], [0.3]]))
    det = tracker.predict_details(np.asarray(other, np.float32))
    assert own["ood"].mean() <= 0.15, own["ood"].mean()  # 5 % quantile, plus search edges
    assert det["ood"].mean() >= own["ood"].mean() + 0.3, (det["ood"].mean(), own["ood"].mean())
    assert np.array_equal(det["fallback"] & det["ood"], det["ood"])  # flagged -> coarse
    np.testing.assert_allclose(
        det["speed_mps"][det["ood"]], det["coarse_speed_mps"][det["ood"]], rtol=1e-12
    )
    # A window that falls back is predicted at its coarse distance.
    np.testing.assert_allclose(
        det["distance_ft"][det["fallback"]], det["coarse_distance_ft"][det["fallback"]], rtol=1e-9
    )


def test_out_of_session_speeds_are_honest_and_feed_the_speed_fusion(fitted):
    """The tracker keeps what it reads off each training window from outside its session:
    one speed per window, as close to the truth as its test-set reading (not the in-sample
    fit), and a speed channel with 3 % per-session noise takes a small weight beside it."""
    from brakedist.models.ordertrack.fusion import SpeedFusion

    tracker, train = fitted.tracker, fitted.train
    oos = tracker.fit_report.out_of_session_speed_mps
    assert oos.shape == (len(train.X),)
    err = np.abs(oos - train.true_mps) / MPH
    assert np.median(err) < 0.5, np.median(err)
    assert np.median(err) > 0, "out-of-session speeds equal to the truth would be a leak"
    rng = np.random.default_rng(9)
    sess = np.unique(train.groups)
    noise = dict(zip(sess.tolist(), np.exp(0.03 * rng.standard_normal(sess.size)), strict=True))
    measured = train.true_mps * np.array([noise[i] for i in train.groups.tolist()])
    f = SpeedFusion().fit(oos, measured, train.y, train.groups, train.surface)
    assert all(w >= 0.7 for w in f.weight.values()), f.weight


def test_fused_tracker_saves_and_serves_a_measured_speed(fitted, tmp_path):
    """ordertrack+speed travels inside model.npz (JSON, no pickle); the torch-free predictor
    fuses a given measured speed with each window's, exactly as the in-memory fusion does,
    and a file fitted without a speed channel refuses one in one line."""
    from brakedist.deploy.runtime import load_predictor
    from brakedist.models.ordertrack.fusion import SpeedFusion

    tracker, train, Xt = fitted.tracker, fitted.train, fitted.test.X
    plain = tmp_path / "plain.npz"
    tracker.save(plain)
    with pytest.raises(InputError, match="without a speed channel"):
        load_predictor(plain).use_measured_speed(9.0)
    tracker.speed_fusion = SpeedFusion().fit(
        tracker.fit_report.out_of_session_speed_mps,
        train.true_mps * 1.01,
        train.y,
        train.groups,
        train.surface,
    )
    try:
        tracker.save(tmp_path / "fused.npz")
    finally:
        tracker.speed_fusion = None
    pred = load_predictor(tmp_path / "fused.npz")
    assert pred.tracker.speed_fusion.weight == pytest.approx(
        SpeedFusion.from_dict(pred.tracker.speed_fusion.to_dict()).weight
    )
    before, earlier = pred.predict(Xt[:4]), pred.contract
    pred.use_measured_speed(9.0)
    # A new contract, not an edit of the one a caller read before.
    assert earlier.model == tracker.name and pred.contract.model == "ordertrack+speed"
    assert pred.contract == dataclasses.replace(earlier, model="ordertrack+speed")
    det = pred.tracker.predict_details(Xt[:4])
    want = pred.tracker.speed_fusion.predict(
        det["speed_mps"], np.full(4, 9.0), det["surface"], det["ood"]
    )["distance_ft"]
    np.testing.assert_allclose(pred.predict(Xt[:4]), want, rtol=1e-12)
    assert not np.allclose(pred.predict(Xt[:4]), before)
    with pytest.raises(InputError, match="not finite"):
        pred.use_measured_speed(float("nan"))


def _bias_coarse(tracker, dlog):
    """Make every coarse log speed read ``dlog`` too high (either estimator)."""
    st = tracker.state
    lv = None if st.coarse_logv is None else st.coarse_logv + dlog
    tracker.state = dataclasses.replace(
        st, speed_intercept=st.speed_intercept + dlog, coarse_logv=lv
    )


def test_a_coarse_speed_far_off_is_overruled_by_a_wider_search(fitted):
    """Where the coarse speed errs by more than the search's +-3 sigma (it does at the ends
    of the trained speed range), the first search misses the true shift and its match is
    weak. The second, +-6 sigma search finds it matching as the training windows do, and
    the window keeps its fine speed; without the second search it falls back to the wrong
    coarse speed."""
    import copy
    import dataclasses

    tracker, X = fitted.tracker, fitted.test.X
    right = tracker.predict_details(X)["speed_mps"]  # with an unbiased coarse speed
    off = copy.deepcopy(tracker)
    # Every coarse speed read 3.5 sigma too fast: the true shift sits outside +-3 sigma.
    _bias_coarse(off, 3.5 * off.state.speed_sigma[0])
    det = off.predict_details(X)
    same = np.abs(np.log(det["speed_mps"] / right)) < 0.002
    assert det["ood"].mean() <= 0.15 and same.mean() >= 0.75, (det["ood"].mean(), same.mean())
    off.config = dataclasses.replace(off.config, research_nsig=0.0)
    before = off.predict_details(X)
    same = np.abs(np.log(before["speed_mps"] / right)) < 0.002
    assert before["ood"].mean() >= 0.6 and same.mean() <= 0.4, (before["ood"].mean(), same.mean())


def test_a_version_2_file_from_before_the_second_search_predicts_as_before(fitted, tmp_path):
    import json as _json

    tracker, X = fitted.tracker, fitted.test.X
    path = tmp_path / "old.npz"
    tracker.save(path)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = _json.loads(bytes(arrays["meta"]).decode())
    keys = ("research_nsig", "research_accept", "shared_lag", "read_fit", "agree_tol", "coarse_k")
    for key in keys:
        del meta["config"][key]  # as written before these settings existed
    # in format version 2, as every file was then (the version named in the format)
    meta["format"] = "brakedist-ordertrack-2"
    del meta["version"], meta["model"]
    arrays["meta"] = np.frombuffer(_json.dumps(meta).encode(), np.uint8)
    np.savez(path, **arrays)
    old = OrderTracker.load(path)
    assert old.config.research_nsig == 0.0
    assert tracker.config.research_nsig > 0.0
    # and it says how it was fitted: per-surface lag, on the alternation's speeds
    assert (old.config.shared_lag, old.config.read_fit) == (False, False)
    assert tracker.config.shared_lag and tracker.config.read_fit
    assert old.config.agree_tol == 0.0 < tracker.config.agree_tol
    assert old.config.coarse_k == 0 < tracker.config.coarse_k  # the ridge's coarse speed
    assert np.isfinite(old.predict_details(X[:4])["coarse_speed_mps"]).all()


def test_a_file_from_before_the_rolling_floor_streams_on_the_longitudinal_test(fitted, tmp_path):
    from brakedist.deploy.runtime import OrderTrackPredictor

    tracker, X = fitted.tracker, fitted.test.X
    assert tracker.state.rolling_floor_g[0] > 0
    path = _crafted(tracker, tmp_path / "old.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != "rolling_floor_g"}
    np.savez(path, **arrays)
    pred = OrderTrackPredictor(path, window_length=X.shape[-1])
    pred.watch_vehicle(X.shape[-1] // 2)
    assert pred.monitor.rolling_floor_g is None
    pred.predict_flagged(X[:5])
    assert pred.monitor.verdict()["hops"] == 5  # zero-mean windows: steady by ax alone


@pytest.mark.parametrize("drop", ["coarse_feats", "templates"])
def test_a_file_missing_state_arrays_is_one_clear_error(fitted, tmp_path, drop):
    """A tracker file without an array prediction reads fails at load with the array's name
    (an InputError: one line and exit 2 from the CLI), not with a KeyError later."""
    tracker = fitted.tracker
    path = tmp_path / "cut.npz"
    tracker.save(path)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != drop}
    np.savez(path, **arrays)
    with pytest.raises(InputError, match=drop):
        OrderTracker.load(path)


def test_a_file_whose_neighbours_do_not_fit_its_features_is_refused(fitted, tmp_path):
    tracker = fitted.tracker
    path = tmp_path / "bad.npz"
    tracker.save(path)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["coarse_feats"] = arrays["coarse_feats"][:, :-1]
    np.savez(path, **arrays)
    with pytest.raises(InputError, match="coarse_feats"):
        OrderTracker.load(path)


def _crafted(tracker, path, config=None, meta=None, **arrays):
    """The fixture's tracker file with settings, metadata or arrays replaced."""
    tracker.save(path)
    with np.load(path) as z:
        a = {k: z[k] for k in z.files}
    m = json.loads(bytes(a["meta"]).decode())
    m["config"].update(config or {})
    m.update(meta or {})
    a.update(arrays)
    a["meta"] = np.frombuffer(json.dumps(m).encode(), np.uint8)
    np.savez(path, **a)
    return path


HOSTILE = {
    # settings that would make prediction allocate terabytes or loop for ever
    "n_fft": ({"config": {"n_fft": 2**40}}, "n_fft"),
    "du": ({"config": {"du": 1e-12}}, "du"),
    "grid": ({"grid": np.array([1e-300, 1e300, 5.0, 13.0])}, "grid"),
    "sample_rate": ({"meta": {"sample_rate": -1.0}}, "sample_rate"),
    "surfaces": ({"meta": {"surfaces": ["asphalt"] * 100}}, "surfaces"),
    "nan": ({"dist_coef": np.full((2, 2), np.nan)}, "not finite"),
    "nan-coarse": ({"speed_intercept": np.array([np.nan])}, "speed_intercept is not finite"),
    "shape": ({"templates": np.zeros((2, 3), np.float32)}, "templates"),
    "shifts": ({"shift_range": np.array([0, 10**12])}, "shift_range"),
    "meta-list": ({}, "not an ordertrack model"),
    # a string where a number goes made a comparison raise TypeError (a crash, not a line)
    "du-string": ({"config": {"du": "0.001"}}, "du"),
    "vehicle-share": ({"config": {"vehicle_ood_share": float("nan")}}, "vehicle_ood_share"),
    "vehicle-windows": ({"config": {"vehicle_min_windows": 0}}, "vehicle_min_windows"),
    "rolling-nan": ({"rolling_floor_g": np.array([np.nan])}, "rolling_floor_g"),
    "rolling-shape": ({"rolling_floor_g": np.zeros(10**6)}, "rolling_floor_g"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_a_crafted_tracker_file_is_one_clear_error_at_load(fitted, tmp_path, case):
    """Values no fit writes, which would crash prediction or make it allocate without
    bound, are refused at load, in one line naming what is wrong."""
    tracker = fitted.tracker
    change, needle = HOSTILE[case]
    kw = dict(change)
    if case == "meta-list":
        path = _crafted(tracker, tmp_path / "m.npz")
        with np.load(path) as z:
            a = {k: z[k] for k in z.files}
        a["meta"] = np.frombuffer(b"[1, 2]", np.uint8)
        np.savez(path, **a)
    else:
        path = _crafted(
            tracker, tmp_path / "m.npz", kw.pop("config", None), kw.pop("meta", None), **kw
        )
    with pytest.raises(InputError, match=needle):
        OrderTracker.load(path)


def test_a_tracker_file_that_inflates_past_the_cap_is_refused_unread(fitted, tmp_path, monkeypatch):
    """A compressed member is measured before it is read (a zip bomb never inflates)."""
    from brakedist.models.ordertrack import file as ordertrack_file

    tracker = fitted.tracker
    path = tmp_path / "bomb.npz"
    tracker.save(path)
    with np.load(path) as z:
        a = {k: z[k] for k in z.files}
    a["padding"] = np.zeros(4 << 20, np.uint8)  # 4 MiB of zeros: a few kB compressed
    np.savez_compressed(path, **a)
    assert path.stat().st_size < 2 << 20
    monkeypatch.setattr(ordertrack_file, "MAX_BYTES", 3 << 20)
    with pytest.raises(InputError, match="inflates"):
        OrderTracker.load(path)
    monkeypatch.setattr(ordertrack_file, "MAX_BYTES", 64 << 20)
    assert OrderTracker.load(path).surfaces == tracker.surfaces  # the check can pass


def test_predict_with_a_crafted_tracker_file_exits_2_in_one_line(fitted, tmp_path):
    """From the command line: exit status 2, one line, bounded memory (an n_fft of 2**40
    would otherwise ask for terabytes at the first window)."""
    from test_hostile import RSS_TORCH_MB, assert_refused, run_cli

    tracker = fitted.tracker
    model = _crafted(tracker, tmp_path / "evil.npz", {"n_fft": 2**40})
    csv = tmp_path / "rec.csv"
    t = np.arange(L + 10) / FS
    csv.write_text("time_s,ax_g,ay_g,az_g\n" + "".join(f"{x:.9f},0,0,0\n" for x in t))
    env = {"BRAKEDIST_CACHE": str(tmp_path / "cache"), "MPLCONFIGDIR": str(tmp_path / "mpl")}
    o = run_cli("predict", model, csv, env=env)
    assert_refused(o, "evil.npz", "n_fft", rss_mb=RSS_TORCH_MB)  # predict, as the others


def test_a_version_2_file_migrates_on_load_and_predicts_as_written(tmp_path):
    """tests/data/ordertrack_v2.npz was written by brakedist 0.1.0 before the model contract
    (format ``brakedist-ordertrack-2``), with the windows and distances it predicted then."""
    from pathlib import Path

    from brakedist.models.ordertrack import file as ordertrack_file

    data = Path(__file__).parent / "data"
    old = OrderTracker.load(data / "ordertrack_v2.npz")
    check = np.load(data / "ordertrack_v2_check.npz")
    np.testing.assert_allclose(old.predict(check["X"]), check["distance_ft"], rtol=1e-9)
    assert old.name == "ordertrack"
    # Saved again, it is a current file: same predictions, the current version recorded.
    old.save(tmp_path / "v3.npz")
    meta, _, _ = ordertrack_file.read_tracker(tmp_path / "v3.npz")
    assert (meta["format"], meta["version"]) == ("brakedist-ordertrack", ordertrack_file.VERSION)
    again = OrderTracker.load(tmp_path / "v3.npz")
    np.testing.assert_allclose(again.predict(check["X"]), check["distance_ft"], rtol=1e-9)


def test_a_file_of_a_newer_version_is_refused_in_one_line(tmp_path):
    from pathlib import Path

    z = np.load(Path(__file__).parent / "data" / "ordertrack_v2.npz")
    meta = json.loads(bytes(z["meta"]).decode())
    meta.update(format="brakedist-ordertrack", version=99)
    arrays = {k: z[k] for k in z.files if k != "meta"}
    blob = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(tmp_path / "new.npz", meta=blob, **arrays)
    with pytest.raises(InputError, match="version 99"):
        OrderTracker.load(tmp_path / "new.npz")


def test_band_keeps_every_searched_shift_on_the_grid():
    # At 25 kHz the grid's margin covers every shift: the band is band_hz exactly. Where
    # 0.45 fs cuts the grid (5 kHz), the band's top comes down so that the slowest searched
    # speed still reads the template on the grid (before, every shift below the reference
    # speed scored -1e6 there); at 500 Hz nothing is left and the fit says so.
    from brakedist.models.ordertrack.config import OrderTrackConfig
    from brakedist.models.ordertrack.fit import _bins, _grid, band_bins

    cfg = OrderTrackConfig()
    v_lo, v_hi = 0.75 * 15 * MPH, 1.2 * 25 * MPH
    kr = (int(np.floor(_bins(cfg, v_lo))), int(np.ceil(_bins(cfg, v_hi))))
    for fs in (25_000.0, 5_000.0, 1_000.0):
        lo, hi = _grid(cfg, fs, v_lo, v_hi)
        u = np.arange(np.log(lo), np.log(hi), cfg.du)
        b0, b1 = band_bins(u, cfg, kr, fs)
        assert b0 - kr[1] >= 0 and b1 - kr[0] <= u.size  # every shift reads T on the grid
        assert np.exp(u[b0]) == pytest.approx(cfg.band_hz[0], rel=2e-3)
        if fs == 25_000.0:
            assert b1 == np.searchsorted(u, np.log(cfg.band_hz[1]))  # unchanged
        else:
            assert np.exp(u[b1 - 1]) < 0.3 * fs  # lowered under 0.45 fs x v_lo / v_ref
    lo, hi = _grid(cfg, 500.0, v_lo, v_hi)
    u = np.arange(np.log(lo), np.log(hi), cfg.du)
    with pytest.raises(InputError, match=r"at least \d+ Hz"):
        band_bins(u, cfg, kr, 500.0)


def test_at_a_low_rate_the_band_comes_down_to_keep_its_span():
    """``band_span_min`` 7.5: where 0.45 fs cuts 150-3000 Hz to under 7.5x, the band's bottom
    comes down to 0.45 fs / 7.5, not under the context band's 60 Hz; from 2.5 kHz up it is
    ``band_hz`` as set; 0 turns it off; a bottom already under 60 Hz is kept."""
    from dataclasses import replace

    from brakedist.models.ordertrack.config import OrderTrackConfig
    from brakedist.models.ordertrack.fit import window_band

    assert OrderTrackConfig().band_span_min == 0.0  # ordertrack's own: off
    assert window_band(OrderTrackConfig(), 1_000.0) == (150.0, 3000.0)
    cfg = replace(OrderTrackConfig(), band_span_min=7.5)
    for fs, lo in ((25_000.0, 150.0), (5_000.0, 150.0), (2_500.0, 150.0), (2_000.0, 120.0),
                   (1_000.0, 60.0), (500.0, 60.0)):  # fmt: skip
        assert window_band(cfg, fs) == pytest.approx((lo, 3000.0)), fs
    assert window_band(replace(cfg, band_span_min=0.0), 1_000.0) == (150.0, 3000.0)
    assert window_band(replace(cfg, band_hz=(40.0, 3000.0)), 500.0) == (40.0, 3000.0)


def test_a_tracker_fits_at_500_hz_on_the_band_it_records(tmp_path):
    """At 500 Hz 150-3000 Hz leaves nothing (150 Hz over 0.45 fs's 225 and the grid's cut):
    ``ordertrack`` refuses the fit, as before. With ``band_span_min`` 7.5 (what
    ``ordertrack+context`` sets) it fits on 60-225 Hz, its file records that band, and the
    loaded tracker predicts as the fitted one does."""
    from dataclasses import replace

    from scipy.signal import resample_poly

    from brakedist.models.ordertrack.config import OrderTrackConfig
    from brakedist.models.registry import create_model

    assert create_model("ordertrack+context", 126, 500.0).config.band_span_min == 7.5
    assert create_model("ordertrack", 126, 500.0).config.band_span_min == 0.0
    rng = np.random.default_rng(0)
    train = _sessions(rng, _car(rng), 18)
    X = resample_poly(train.X, 1, 50, axis=-1).astype(np.float32)
    with pytest.raises(InputError, match="500 Hz"):
        OrderTracker(500.0).fit(X, train.y, train.meta())
    cfg = replace(OrderTrackConfig(), band_span_min=7.5)
    tracker = OrderTracker(500.0, cfg).fit(X, train.y, train.meta())
    assert tracker.config.band_hz == (60.0, 3000.0)
    tracker.save(tmp_path / "m.npz")
    back = OrderTracker.load(tmp_path / "m.npz")
    assert back.config.band_hz == (60.0, 3000.0)
    np.testing.assert_allclose(back.predict(X[:8]), tracker.predict(X[:8]), rtol=1e-9)
