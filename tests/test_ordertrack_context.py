"""``ordertrack+context``: the seconds before each window, never a sample after it."""

from __future__ import annotations

import numpy as np
import pytest

from brakedist.data import build_windows, gather, load_dataset
from brakedist.errors import InputError
from brakedist.models.contract import fit_windows
from brakedist.models.ordertrack import OrderTracker
from brakedist.models.ordertrack.context import held_samples
from brakedist.models.registry import create_model, model_names
from brakedist.sim import ProtocolConfig, SimParams, simulate_dataset

RATE = 5000.0  # a MEMS logger's rate: small arrays, the same code path as 25 kHz
LENGTH = 1258  # 0.25 s


@pytest.fixture(scope="module")
def sim_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("ctx") / "d"
    cfg = ProtocolConfig(sessions_per_surface=5, sample_rate=RATE, seed=3)
    return load_dataset(simulate_dataset(out, cfg, SimParams(), progress=False))


@pytest.fixture(scope="module")
def fitted(sim_set):
    table = build_windows(sim_set, range(sim_set.n_sessions), LENGTH)
    return fit_windows("ordertrack+context", sim_set, table), table


def test_context_is_the_span_before_the_window_and_nan_where_the_span_began_later(sim_set):
    table = build_windows(sim_set, range(sim_set.n_sessions), LENGTH)
    c = 2000
    x = gather(sim_set, table, context=c)
    assert x.shape == (len(table), 3, c + LENGTH)
    np.testing.assert_array_equal(x[..., c:], gather(sim_set, table))  # the window itself
    for j in (0, 1, 5, len(table) - 1):
        s, start = int(table.session[j]), int(table.start[j])
        first = sim_set.entries[s].valid_start
        sig = sim_set.signal(s)
        lo = max(first, start - c)
        held = start + LENGTH - lo
        np.testing.assert_array_equal(x[j, :, c + LENGTH - held :], sig[lo : start + LENGTH].T)
        assert np.isnan(x[j, :, : c + LENGTH - held]).all()  # nothing before the valid span
        assert held_samples(x[j : j + 1])[0] == held


def test_the_registry_lists_it_and_its_input_contract_holds_the_context():
    assert "ordertrack+context" in model_names()
    m = create_model("ordertrack+context", LENGTH, RATE)
    assert m.context_samples == int(round(1.5 * RATE))
    assert create_model("ordertrack", LENGTH, RATE).context_samples == 0


def test_says_which_windows_read_context_and_falls_back_to_the_window_at_a_span_start(fitted):
    tracker, _ = fitted
    ds_windows = tracker.context_samples + tracker.window_length
    rng = np.random.default_rng(0)
    x = rng.normal(0.0, 0.01, (4, 3, ds_windows)).astype(np.float32)
    x[:2, :, : tracker.context_samples] = np.nan  # no context: a lone window
    det = tracker.predict_details(x)
    assert list(det["speed_source"]) == ["window", "window", "context", "context"]
    np.testing.assert_allclose(det["context_s"], [0, 0, 1.5, 1.5])
    # a window without context reads as the quarter-second tracker would read it
    alone = tracker._details(x[:2, :, tracker.context_samples :])
    np.testing.assert_array_equal(det["distance_ft"][:2], alone["distance_ft"])
    with pytest.raises(InputError, match="context samples"):
        tracker.predict_details(x[..., 10:])  # not the contract's length


def test_each_window_is_read_by_one_tracker_and_reads_as_that_tracker_alone(fitted):
    """predict_details reads each window with only the tracker that answers for it (the other's
    work would be thrown away); the rows come back in order, each as its tracker reads it."""
    tracker, _ = fitted
    c = tracker.context_samples
    x = np.random.default_rng(4).normal(0.0, 0.01, (6, 3, c + tracker.window_length))
    x = x.astype(np.float32)
    x[[0, 3, 4], :, :c] = np.nan  # rows 0, 3, 4 without context
    det = tracker.predict_details(x)
    win = tracker._details(x[[0, 3, 4]][..., c:])
    ctx = tracker.context._details(x[[1, 2, 5]])
    for k in win:
        np.testing.assert_array_equal(det[k][[0, 3, 4]], win[k])
        np.testing.assert_array_equal(det[k][[1, 2, 5]], ctx[k])
    for rows in ([0, 3], [1, 2]):  # every window one tracker's, either way
        one = tracker.predict_details(x[rows])
        np.testing.assert_array_equal(one["distance_ft"], det["distance_ft"][rows])
    empty = tracker.predict_details(x[:0])
    assert empty["distance_ft"].shape == (0,) and empty["speed_source"].shape == (0,)


def test_a_window_with_its_own_length_of_context_reads_the_context(fitted):
    """The context tracker is fitted on windows with context_min_s (0.5 s) of context and
    reads every window with context_read_s (0.25 s) of it; under that, the window's."""
    tracker, _ = fitted
    cfg, c, L = tracker.config, tracker.context_samples, tracker.window_length
    assert cfg.context_read_s == 0.25 < cfg.context_min_s == 0.5
    x = np.random.default_rng(2).normal(0.0, 0.01, (3, 3, c + L)).astype(np.float32)
    read = int(round(cfg.context_read_s * RATE))
    for i, held in enumerate((read - 1, read, int(round(cfg.context_min_s * RATE)))):
        x[i, :, : c - held] = np.nan
    det = tracker.predict_details(x)
    assert list(det["speed_source"]) == ["window", "context", "context"]


def test_a_file_from_before_context_read_s_reads_as_it_was_written(fitted, tmp_path):
    """A context tracker saved before the setting existed reads with context_min_s, as it
    did then (its settings lack context_read_s)."""
    import json

    tracker, _ = fitted
    tracker.save(tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz") as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(bytes(arrays["meta"]).decode())
    del meta["config"]["context_read_s"]
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(tmp_path / "old.npz", **arrays)
    back = OrderTracker.load(tmp_path / "old.npz")
    assert back.config.context_read_s == back.config.context_min_s == 0.5


def test_saved_and_loaded_it_predicts_the_same(fitted, sim_set, tmp_path):
    tracker, table = fitted
    x = gather(sim_set, table, tracker.context_samples)
    a = tracker.predict_details(x)
    tracker.save(tmp_path / "m.npz")
    back = OrderTracker.load(tmp_path / "m.npz")
    assert back.name == "ordertrack+context" and back.context is not None
    assert back.context_samples == tracker.context_samples
    b = back.predict_details(x)
    for k in ("distance_ft", "speed_mps", "context_s"):
        np.testing.assert_allclose(b[k], a[k], rtol=1e-9)
    assert (b["speed_source"] == a["speed_source"]).all()
    assert (a["speed_source"] == "context").mean() > 0.5  # most windows had their context


def test_a_window_with_a_short_context_gets_its_own_taper_and_the_full_windows_level(fitted):
    """The spectrum of a window whose first samples are NaN is that of its held samples with
    their own Hann taper, and its band levels are those a full window of the same signal
    has: how much context there was does not move a level."""
    from brakedist.models.ordertrack.logspec import spectra

    tracker, _ = fitted
    cfg, n, pad = tracker.config, 4096, 3000
    rng = np.random.default_rng(1)
    full = rng.normal(0.0, 0.01, (8, 3, pad + n)).astype(np.float32)  # white noise
    padded = full.copy()
    padded[..., :pad] = np.nan
    s_pad, f_pad = spectra(padded, RATE, cfg, 100.0, 2000.0)
    s_own, _ = spectra(full[..., pad:], RATE, cfg, 100.0, 2000.0)
    _, f_full = spectra(full, RATE, cfg, 100.0, 2000.0)
    assert abs(float(np.mean(f_pad - f_full))) < 0.05  # the same level (log power)
    assert abs(float(np.mean(f_pad - f_full))) < abs(np.log(n / (pad + n))) / 5
    np.testing.assert_allclose(s_pad, s_own, atol=1e-3)  # the held samples' own spectrum


def _session_span(ds, i):
    e = ds.entries[i]
    return e.valid_start, e.valid_stop, np.asarray(ds.signal(i)[e.valid_start : e.valid_stop])


def test_a_file_and_a_stream_read_the_context_a_data_set_gives(fitted, sim_set, tmp_path):
    """predict on a file, the stream and the data set path cut the same windows with the same
    context: the span before each window, NaN before the span (the stream: its own past)."""
    import io
    import json

    from brakedist.deploy.files import predict_file
    from brakedist.deploy.runtime import load_predictor
    from brakedist.deploy.stream import Streamer, run_stream

    tracker, _ = fitted
    tracker.save(tmp_path / "m.npz")
    pred = load_predictor(tmp_path / "m.npz")
    assert pred.contract.context_samples == tracker.context_samples
    assert pred.contract.input_samples == tracker.context_samples + pred.contract.window_length
    i = 0
    a, b, span = _session_span(sim_set, i)
    table = build_windows(sim_set, [i], LENGTH)
    want = tracker.predict_details(gather(sim_set, table, tracker.context_samples))
    got = predict_file(
        pred, sim_set.root / "brake_data_csv" / sim_set.entries[i].file, start=a, stop=b
    )
    np.testing.assert_allclose(
        [w["prediction_ft"] for w in got["windows"]], want["distance_ft"], rtol=1e-6
    )
    t = np.arange(len(span)) / RATE
    lines = [b"time_s,ax_g,ay_g,az_g\n"] + [
        f"{ti:.9f},{x:.9g},{y:.9g},{z:.9g}\n".encode()
        for ti, (x, y, z) in zip(t, span, strict=True)
    ]
    out = io.StringIO()
    run_stream(Streamer(pred, vehicle_check=False), lines, out)
    recs = [json.loads(s) for s in out.getvalue().splitlines() if '"estimate_ft"' in s]
    est = [r["estimate_ft"] for r in recs if r.get("estimate_ft") is not None]
    np.testing.assert_allclose(est, want["distance_ft"][: len(est)], atol=2e-3)  # 3 decimals
    assert len(est) == len(want["distance_ft"])
    # Both say which windows had too little context to read it (a span's first windows).
    short = (want["speed_source"] == "window").tolist()
    assert any(short) and not all(short)
    assert [("short_context" in w["flags"]) for w in got["windows"]] == short
    assert [("short_context" in r["flags"]) for r in recs] == short


def test_the_estimator_takes_the_context_as_the_samples_before_each_window(
    sim_set, fitted, tmp_path
):
    from brakedist.estimator import BrakeDistanceRegressor

    table = build_windows(sim_set, range(sim_set.n_sessions), LENGTH)
    c = int(round(1.5 * RATE))
    x = gather(sim_set, table, c)
    s = table.session
    meta = {
        "groups": s,
        "surface": sim_set.surfaces[s],
        "speed_mph": sim_set.speeds_mph[s],
    }
    est = BrakeDistanceRegressor(model="ordertrack+context", sample_rate=RATE)
    est.fit(x, sim_set.labels[s], **meta)
    assert est.length_ == LENGTH
    direct, _ = fitted  # fit_windows on the same windows (the module's fit)
    np.testing.assert_allclose(est.predict(x), direct.predict(x), rtol=1e-9)
    est.save(tmp_path / "e.npz")
    back = BrakeDistanceRegressor.load(tmp_path / "e.npz")
    np.testing.assert_allclose(back.predict(x), est.predict(x), rtol=1e-9)
    bad = x.copy()
    bad[0, 1, -5] = np.nan  # inside the window itself: refused
    with pytest.raises(InputError, match="NaN"):
        est.predict(bad)
    # The flags brakedist predict gives, from the estimator: the signal's guards on the
    # window (not its context) and the tracker's own.
    det = est.predict_details(x[:6])
    np.testing.assert_array_equal(det["distance_ft"], est.predict(x[:6]))
    src = direct.predict_details(x[:6])["speed_source"]
    assert [("short_context" in f) for f in det["flags"]] == (src == "window").tolist()
    odd = x[:3].copy()
    odd[0, :, -LENGTH:] = 0.0  # a dead sensor: every channel stuck
    odd[1, 2, -10] = 1e30  # a sample far past the sensor's range
    rng = np.random.default_rng(0)
    odd[2] = rng.normal(0.0, 0.05, odd[2].shape)  # white noise: no tyre in it
    flags = est.predict_details(odd)["flags"]
    assert "flat" in flags[0] and "clipped" in flags[1]
    assert "ood_tones" in flags[2] and "fallback" in flags[2]


def test_a_non_finite_sample_in_the_context_ends_what_is_held_there(fitted):
    """A value past float32's range in the context (a stream row that overflowed) is a break:
    the context held is what follows it, never a spectrum of inf."""
    tracker, _ = fitted
    n = tracker.context_samples + tracker.window_length
    rng = np.random.default_rng(2)
    x = rng.normal(0.0, 0.01, (3, 3, n)).astype(np.float32)
    x[1, 2, 100] = np.inf  # one axis, early in the context
    x[2, 0, tracker.context_samples - 5] = np.nan  # just before the window
    assert list(held_samples(x)) == [n, n - 101, tracker.window_length + 4]
    det = tracker.predict_details(x)
    assert np.isfinite(det["distance_ft"]).all() and np.isfinite(det["score"]).all()
    assert list(det["speed_source"]) == ["context", "context", "window"]


def test_a_file_whose_context_does_not_fit_is_one_clear_error(fitted, tmp_path):
    import json
    import zipfile

    tracker, _ = fitted
    tracker.save(tmp_path / "m.npz")
    with zipfile.ZipFile(tmp_path / "m.npz") as z:
        members = {n: z.read(n) for n in z.namelist()}
    meta = json.loads(np.load(tmp_path / "m.npz")["meta"].tobytes().decode())
    meta["context"]["window_length"] += 1000
    blob = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    arrays = dict(np.load(tmp_path / "m.npz"))
    arrays["meta"] = blob
    np.savez(tmp_path / "bad.npz", **arrays)
    assert members  # the original file was a zip of arrays
    with pytest.raises(InputError, match="context"):
        OrderTracker.load(tmp_path / "bad.npz")


def test_a_stored_context_file_predicts_as_written():
    """tests/data/ordertrack_v3_context.npz was written by brakedist at 4349dbe (before the
    typed state and context_read_s): a 1 kHz ordertrack+context, with 24 windows, their
    context and what it predicted then; windows with 0.38 s of context were read by the
    window tracker then and still are (it reads with the context it was fitted on)."""
    from pathlib import Path

    data = Path(__file__).parent / "data"
    old = OrderTracker.load(data / "ordertrack_v3_context.npz")
    check = np.load(data / "ordertrack_v3_context_check.npz")
    det = old.predict_details(check["X"])
    np.testing.assert_allclose(det["distance_ft"], check["distance_ft"], rtol=1e-9)
    np.testing.assert_allclose(det["speed_mps"], check["speed_mps"], rtol=1e-9)
    assert (det["speed_source"] == check["speed_source"]).all()
    assert old.config.context_read_s == old.config.context_min_s


def test_the_floor_follows_the_signal_held_in_steps_of_a_window_and_is_never_raised():
    """context_floor against its closed form: each group's median ratio over the median of
    the windows the floor was learned on, capped at 1, 1 where a group is too thin."""
    from brakedist.models.ordertrack.context import FLOOR_MIN_WINDOWS, context_floor

    w = 0.25
    held = np.r_[np.full(20, 0.5), np.full(30, 0.75), np.full(30, 1.0), np.full(3, 1.25)]
    held = np.r_[held, np.full(40, 2.0)]
    ratio = np.r_[np.full(20, 0.7), np.full(30, 1.4), np.full(30, 2.0), np.full(3, 0.1)]
    ratio = np.r_[ratio, np.full(40, 1.4)]
    got = context_floor(ratio, held, w, min_held_s=0.75)
    np.testing.assert_allclose(got[0], [0.5, 0.75, 1.0, 1.25, 1.5])
    # reference: the median over held >= 0.75 s (30 x 1.4, 30 x 2.0, 3 x 0.1, 40 x 1.4) = 1.4
    np.testing.assert_allclose(got[1], [0.5, 1.0, 1.0, 1.0, 1.0])
    assert 3 < FLOOR_MIN_WINDOWS  # the 1.25 s group (median 0.1) is too thin to lower its floor


def test_a_window_holding_exactly_a_groups_signal_reads_that_group():
    from brakedist.models.ordertrack.context import floor_scale

    L, fs = 6288, 25_000.0
    table = np.stack([L / fs * np.arange(2, 7), [0.5, 0.6, 0.7, 0.8, 0.9]])
    held = np.array([L, 2 * L, 3 * L, 4 * L, 6 * L, 9 * L]) / fs  # counts of samples / rate
    np.testing.assert_allclose(floor_scale(table, held), [0.5, 0.5, 0.6, 0.7, 0.9, 0.9])
    assert floor_scale(None, held) is None


def test_the_fit_records_the_floor_by_context_and_a_lower_floor_flags_fewer(fitted, sim_set):
    """The context tracker records its floor by the signal held; the window tracker has none.
    Read with every factor 1, it reads as with none (bit for bit); with a lower floor its ood
    windows are a subset of those under the full one."""
    from dataclasses import replace

    tracker, table = fitted
    sub = tracker.context
    fc = sub.state.floor_context
    assert tracker.state.floor_context is None and fc.shape == (2, 5)
    np.testing.assert_allclose(fc[0], tracker.window_length / RATE * np.arange(2, 7))
    assert ((fc[1] > 0) & (fc[1] <= 1)).all()
    x = gather(sim_set, table, tracker.context_samples)
    kept = sub.state
    try:
        sub.state = replace(kept, floor_context=None)
        none = tracker.predict_details(x)
        sub.state = replace(kept, floor_context=np.stack([fc[0], np.ones(5)]))
        ones = tracker.predict_details(x)
        sub.state = replace(kept, floor_context=np.stack([fc[0], np.full(5, 0.5)]))
        low = tracker.predict_details(x)
    finally:
        sub.state = kept
    for k in ("distance_ft", "speed_mps", "ood", "score"):
        np.testing.assert_array_equal(ones[k], none[k])
    assert not (low["ood"] & ~none["ood"]).any()
    assert low["ood"].sum() < none["ood"].sum()  # the half floor lets some windows through


def test_a_file_whose_floor_by_context_is_not_finite_is_one_clear_error(fitted, tmp_path):
    tracker, _ = fitted
    tracker.save(tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz") as z:
        arrays = {k: z[k] for k in z.files}
    back = OrderTracker.load(tmp_path / "m.npz")
    np.testing.assert_array_equal(
        back.context.state.floor_context, tracker.context.state.floor_context
    )
    arrays["context__floor_context"] = np.full((2, 5), np.nan)
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(InputError, match="floor_context"):
        OrderTracker.load(tmp_path / "bad.npz")


def test_a_read_threshold_above_any_context_fits_without_a_floor_table(sim_set):
    """context_read_s past the context itself: no window is read with its context, so the
    fit has no windows to group and records no floor by the signal held (it refused once)."""
    from brakedist.models.ordertrack import OrderTrackConfig

    table = build_windows(sim_set, range(sim_set.n_sessions), LENGTH)
    cfg = OrderTrackConfig(context_s=1.0, oos_folds=0, context_read_s=2.0, band_span_min=7.5)
    model = fit_windows("ordertrack+context", sim_set, table, config=cfg)
    assert model.context is not None and model.context.state.floor_context is None
    x = gather(sim_set, table, model.context_samples)
    assert (model.predict_details(x)["speed_source"] == "window").all()
