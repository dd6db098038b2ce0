"""ordertrack+speed: the tracker's speed fused with a measured speed channel."""

from __future__ import annotations

import numpy as np
import pytest

from brakedist.errors import InputError
from brakedist.models.ordertrack.fusion import WEIGHTS, SpeedFusion

MU = {"asphalt": 0.8, "concrete": 0.86}


def _distance_ft(v, surface):
    mu = np.array([MU[s] for s in surface])
    return (0.2 * v + v * v / (2 * mu * 9.80665)) / 0.3048


def _set(rng, n_per=20, windows=4, tracker_noise=0.0, measured_noise=0.0, measured_scale=1.0):
    """Sessions of two surfaces: the true speed, a tracker reading with per-window log-normal
    noise, and a per-session measured speed with its own noise and a constant scale."""
    v, g, s, vt, vm = [], [], [], [], []
    for sid in range(2 * n_per):
        surface = "asphalt" if sid < n_per else "concrete"
        true = rng.uniform(6.0, 12.0)
        meas = true * measured_scale * np.exp(measured_noise * rng.standard_normal())
        for _ in range(windows):
            v.append(true)
            g.append(sid)
            s.append(surface)
            vt.append(true * np.exp(tracker_noise * rng.standard_normal()))
            vm.append(meas)
    v, s = np.array(v), np.array(s)
    return np.array(vt), np.array(vm), _distance_ft(v, s), np.array(g), s


def test_an_exact_speed_channel_up_to_scale_takes_all_the_weight():
    """A measured speed off by a constant 2 % and a noisy tracker: w = 0, the 2 % is absorbed
    by the distance fit, and the distances are exact (d = a v + b v^2 is the label's form)."""
    rng = np.random.default_rng(0)
    vt, vm, y, g, s = _set(rng, tracker_noise=0.03, measured_scale=1.02)
    f = SpeedFusion().fit(vt, vm, y, g, s)
    assert f.weight == {"asphalt": 0.0, "concrete": 0.0}
    test = _set(rng, n_per=5, tracker_noise=0.03, measured_scale=1.02)
    pred = f.predict(test[0], test[1], test[4])["distance_ft"]
    np.testing.assert_allclose(pred, test[2], rtol=1e-9)


def test_an_exact_tracker_takes_all_the_weight_over_a_noisy_channel():
    rng = np.random.default_rng(1)
    vt, vm, y, g, s = _set(rng, measured_noise=0.03)
    f = SpeedFusion().fit(vt, vm, y, g, s)
    assert f.weight == {"asphalt": 1.0, "concrete": 1.0}


def test_equal_independent_errors_blend_near_half_and_beat_either_alone():
    """Two readings with equal independent log errors: the best blend is w = 1/2 (variance
    halved); the picked weight lies near it and the fused MAE on new sessions is below
    both single-input fits (w pinned to 0 and to 1)."""
    rng = np.random.default_rng(2)
    vt, vm, y, g, s = _set(rng, n_per=60, windows=1, tracker_noise=0.02, measured_noise=0.02)
    f = SpeedFusion().fit(vt, vm, y, g, s)
    assert all(0.3 <= w <= 0.7 for w in f.weight.values()), f.weight
    tvt, tvm, ty, _, ts = _set(rng, n_per=60, windows=1, tracker_noise=0.02, measured_noise=0.02)

    def mae(weight):
        ff = SpeedFusion().fit(vt, vm, y, g, s)
        if weight is not None:
            for k in ff.weight:
                ff.weight[k] = weight
        return np.mean(np.abs(ff.predict(tvt, tvm, ts)["distance_ft"] - ty))

    fused, meas_only, track_only = mae(None), mae(0.0), mae(1.0)
    assert fused < meas_only and fused < track_only, (fused, meas_only, track_only)


def test_flagged_windows_use_the_measured_speed_alone():
    rng = np.random.default_rng(3)
    vt, vm, y, g, s = _set(rng, measured_noise=0.03)
    f = SpeedFusion().fit(vt, vm, y, g, s)
    ood = np.zeros(len(vt), bool)
    ood[::2] = True
    out = f.predict(vt * 1.5, vm, s, ood)  # a tracker reading far off on every window
    np.testing.assert_allclose(out["speed_mps"][ood], vm[ood])
    assert not np.allclose(out["speed_mps"][~ood], vm[~ood])


def test_state_round_trips_and_malformed_states_are_refused():
    rng = np.random.default_rng(4)
    vt, vm, y, g, s = _set(rng, tracker_noise=0.01, measured_noise=0.01)
    f = SpeedFusion().fit(vt, vm, y, g, s)
    assert set(f.train_mae_ft["asphalt"]) == {f"{w:g}" for w in WEIGHTS}
    g2 = SpeedFusion.from_dict(f.to_dict())
    np.testing.assert_array_equal(
        g2.predict(vt, vm, s)["distance_ft"], f.predict(vt, vm, s)["distance_ft"]
    )
    with pytest.raises(InputError):
        SpeedFusion.from_dict({"weight": {"asphalt": 2.0}, "dist_coef": {"asphalt": [1, 2]}})
    with pytest.raises(InputError):
        SpeedFusion.from_dict({"weight": []})


def test_bad_inputs_are_one_clear_error():
    rng = np.random.default_rng(5)
    vt, vm, y, g, s = _set(rng, n_per=3)
    with pytest.raises(InputError, match="not finite"):
        SpeedFusion().fit(vt, np.where(np.arange(len(vm)) == 0, np.nan, vm), y, g, s)
    with pytest.raises(InputError, match="two training sessions"):
        SpeedFusion().fit(vt[:4], vm[:4], y[:4], g[:4], s[:4])
    f = SpeedFusion().fit(vt, vm, y, g, s)
    with pytest.raises(InputError, match="no fit for surface"):
        f.predict(vt[:1], vm[:1], np.array(["gravel"]))
    with pytest.raises(InputError, match="before fit"):
        SpeedFusion().predict(vt, vm, s)


def test_predict_refuses_a_speed_for_a_model_that_reads_the_window_only(monkeypatch, tmp_path):
    import brakedist.predict as P
    from brakedist.deploy.runtime import InputContract, WindowOnly

    class Network(WindowOnly):  # what an ONNX or torch predictor is to predict_session
        contract = InputContract(sample_rate=25_000.0, window_length=8, model="stand-in")

    monkeypatch.setattr(P, "load_predictor", lambda run: Network())
    with pytest.raises(InputError, match="--speed-mph needs an ordertrack") as err:
        P.predict_session(tmp_path / "model.onnx", tmp_path / "s.csv", speed_mph=30.0)
    assert err.value.file is not None and err.value.file.endswith("model.onnx")


def _fresh(models):
    rows = [
        {
            "model": m,
            "kind": k,
            "mae_ft": v,
            "mae_ci": [v - 0.1, v + 0.1],
            "ratio_to_oracle": v / 1.2,
            "ratio_ci": [0.9, 1.1],
        }
        for m, k, v in models
    ]
    return {
        "rows": rows,
        "n_sessions": 100,
        "n_windows": 400,
        "seed": 1001,
        "car_seed": 1,
        "note": "fresh",
        "data": "/x",
        "length": 6288,
    }


def test_the_results_say_what_the_accelerometer_adds_over_a_speed_sensor():
    from brakedist.report.sentences import speed_sensor_sentence
    from brakedist.report.tables import fresh_table

    plain = _fresh([("ordertrack", "ours", 1.3), ("nominal_speed", "reference", 2.0)])
    assert speed_sensor_sentence(plain) is None and speed_sensor_sentence(None) is None
    assert 'id="speed-sensor"' not in fresh_table({"fresh": plain})
    both = _fresh(
        [
            ("ordertrack", "ours", 1.30),
            ("measured_speed", "reference", 1.25),
            ("ordertrack+speed", "fusion", 1.21),
        ]
    )
    text = speed_sensor_sentence(both)
    assert "1.25 ft [1.15, 1.35]" in text and "1.21 ft" in text and "1.30 ft" in text
    assert "0.04 ft better" in text
    worse = _fresh([("measured_speed", "reference", 1.20), ("ordertrack+speed", "fusion", 1.26)])
    assert "0.06 ft worse" in speed_sensor_sentence(worse)
    assert 'id="speed-sensor"' in fresh_table({"fresh": both})
