"""The order tracker's typed state: its arrays round trip, its checks, its grid."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from brakedist.errors import InputError
from brakedist.models.ordertrack import OrderTracker
from brakedist.models.ordertrack.logspec import log_axis
from brakedist.models.ordertrack.state import LogGrid, TrackerState, spec

FS = 25_000.0


@pytest.fixture(scope="module")
def tracker() -> OrderTracker:
    """A tiny fitted tracker (the synthetic car of test_ordertrack)."""
    from test_ordertrack import _car, _sessions  # a test module: imported when it runs

    rng = np.random.default_rng(0)
    train = _sessions(rng, _car(rng), 6, windows=2)
    return OrderTracker(FS).fit(train.X, train.y, train.meta())


def _load(arrays: dict, tracker: OrderTracker) -> TrackerState:
    return TrackerState.from_arrays(
        arrays, tracker.config, "model.npz", n_surfaces=2, sample_rate=tracker.sample_rate
    )


def test_the_state_round_trips_through_its_arrays(tracker):
    arrays = tracker.state.to_arrays()
    again = _load(arrays, tracker)
    assert again.grid == tracker.state.grid
    back = again.to_arrays()
    assert list(back) == list(arrays)  # the file's keys, in the fit's order
    for k, v in arrays.items():
        assert back[k].dtype == v.dtype and np.array_equal(back[k], v), k
    # a fit has every field but the context tracker's own floor by the signal held
    assert set(arrays) == {f.name for f in dataclasses.fields(TrackerState)} - {"floor_context"}


def test_the_fit_writes_the_dtypes_and_shapes_the_specs_name(tracker):
    st = tracker.state
    sizes = {"S": 2, "F": st.feat_mean.size, "U": st.grid.n_bins, "N": st.coarse_logv.size}
    for k, a in st.to_arrays().items():
        s = spec(k)
        assert a.dtype == np.dtype(s.dtype), k
        assert a.shape == tuple(sizes.get(d, d) for d in s.shape), k


def test_the_grid_counts_its_bins_in_one_place(tracker):
    g = tracker.state.grid
    assert g.n_bins == log_axis(g.lo_hz, g.hi_hz, g.du).size == tracker.state.fixed.shape[-1]
    assert g.du == tracker.config.du
    assert LogGrid.from_array(g.to_array(), g.du) == g
    assert g.to_array().dtype == np.float64 and g.to_array().shape == (4,)
    assert g.v_lo_mps < g.v_hi_mps and g.lo_hz < g.hi_hz


def test_fields_older_files_lack_are_none_and_not_written(tracker):
    arrays = tracker.state.to_arrays()
    for k in ("rolling_floor_g", "train_speed_range", "scale_se"):
        del arrays[k]
    st = _load(arrays, tracker)
    assert st.rolling_floor_g is None and st.scale_se is None
    assert "rolling_floor_g" not in st.to_arrays()


#: A field replaced -> the one line the file check has always given for it.
BAD = {
    "shape": ({"dist_coef": np.ones((3, 2))}, r"dist_coef has shape \(3, 2\), not \(2, 2\)"),
    "zero-scale": ({"feat_scale": np.zeros(144)}, "feat_scale holds values outside 0.001-1000"),
    "sigma": ({"speed_sigma": np.array([2.0])}, r"speed_sigma 2 is not in \(0, 1\]"),
    "nan": ({"surface_offset": np.array([np.nan, 0.0])}, "surface_offset is not finite numbers"),
    "float-shifts": ({"shift_range": np.array([0.0, 9.0])}, "shift_range holds float64 values"),
    "grid": ({"grid": np.array([10.0, 1.0, 5.0, 13.0])}, "grid .* is not 0 < lo < hi"),
    "rolling": ({"rolling_floor_g": np.array([-1.0])}, "rolling_floor_g .* >= 0"),
    # new with the typed state: a ridge file with this crashed at its first prediction
    "ridge-shape": ({"speed_coef": np.ones(143)}, r"speed_coef has shape \(143,\), not \(144,\)"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_wrong_field_is_refused_in_the_file_checks_words(tracker, tmp_path, case):
    """From the arrays and from a file alike: the same InputError, in one line."""
    change, words = BAD[case]
    arrays = {**tracker.state.to_arrays(), **change}
    with pytest.raises(InputError, match=words) as direct:
        _load(arrays, tracker)
    assert "\n" not in str(direct.value)
    tracker.save(tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz") as z:
        a = {k: z[k] for k in z.files}
    np.savez(tmp_path / "m.npz", **{**a, **change})
    with pytest.raises(InputError, match=words) as loaded:
        OrderTracker.load(tmp_path / "m.npz")
    assert loaded.value.message == direct.value.message


def test_a_missing_field_is_named(tracker):
    arrays = tracker.state.to_arrays()
    del arrays["templates"], arrays["coarse_logv"]
    with pytest.raises(InputError, match="ordertrack model lacks templates, coarse_logv"):
        _load(arrays, tracker)


def test_a_fitted_and_a_loaded_tracker_hold_the_same(tracker, tmp_path):
    """The same attributes and the same state; the fit's own outputs are the fit report's,
    which a file does not hold."""
    tracker.save(tmp_path / "m.npz")
    loaded = OrderTracker.load(tmp_path / "m.npz")
    assert vars(loaded).keys() == vars(tracker).keys()
    assert loaded.fit_report is None and tracker.fit_report is not None
    assert tracker.fit_report.state is tracker.state
    a, b = tracker.state.to_arrays(), loaded.state.to_arrays()
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert loaded.scale_se == tracker.scale_se


def test_the_file_holds_the_state_arrays_and_meta_only(tracker, tmp_path):
    tracker.save(tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz") as z:
        assert z.files == ["meta", *tracker.state.to_arrays()]
        assert json.loads(bytes(z["meta"]).decode())["model"] == "ordertrack"
