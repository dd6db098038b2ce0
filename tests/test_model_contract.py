"""The one model contract: the tracker on every user path, as a network is.

``brakedist models`` lists it, ``train`` fits it by default into a run folder of a network's
shape, every command that takes a run takes that folder, and the estimator fits it on
metadata routed the scikit-learn way. Bad input on these paths is one line and exit 2.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from brakedist.cli import app
from brakedist.errors import InputError
from conftest import write_tiny_dataset

runner = CliRunner()


def _cli(*args: str, input: str | None = None):
    return runner.invoke(app, [str(a) for a in args], input=input)


def _one_line_error(res) -> str:
    assert res.exit_code == 2, (res.exit_code, res.output)
    err = res.stderr.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in res.output, err
    return err


@pytest.fixture(scope="module")
def tracker_run(tmp_path_factory):
    """``brakedist train DATASET --out RUN`` with no --model (the default: the tracker)."""
    mp = pytest.MonkeyPatch()
    mp.setenv("BRAKEDIST_CACHE", str(tmp_path_factory.mktemp("cache")))
    mp.setenv("MPLCONFIGDIR", str(tmp_path_factory.mktemp("mpl")))
    root = tmp_path_factory.mktemp("contract")
    try:
        data = write_tiny_dataset(root / "data", seed=0)
        other = write_tiny_dataset(root / "other", seed=1)
        run = root / "run"
        res = _cli("train", data, "--out", run, "--quiet", "--json")
        assert res.exit_code == 0, res.output
        yield data, other, run, json.loads(res.stdout)
    finally:
        mp.undo()


def test_models_lists_the_tracker_as_torch_free():
    res = _cli("models", "--json")
    assert res.exit_code == 0, res.output
    rows = {r["name"]: r for r in json.loads(res.stdout)}
    assert rows["ordertrack"]["kind"] == "tracker" and rows["ordertrack"]["torch_free"] is True
    assert rows["ordertrack+speed"]["kind"] == "tracker"
    assert rows["resnet1d"]["kind"] == "network" and rows["resnet1d"]["torch_free"] is False
    table = _cli("models")
    assert table.exit_code == 0 and "ordertrack" in table.stdout and "tracker" in table.stdout


def test_train_fits_the_tracker_by_default_into_a_run_folder(tracker_run):
    _, _, run, metrics = tracker_run
    spec = json.loads((run / "run.json").read_text())["spec"]
    assert spec["model"] == "ordertrack+context" and spec["protocol"] == "session"
    assert (run / "model.npz").is_file() and not (run / "best.ckpt").exists()
    assert metrics["model"] == "ordertrack+context" and metrics["n_windows"] > 0
    assert {"mean", "nominal_speed", "oracle"} <= set(metrics["references"])
    assert metrics["n_fitted_values"] > 0 and metrics["macs_per_window"]["total"] > 0
    assert metrics["speed_rmse_mph"] is not None  # tiny_dataset has truth.csv
    on_disk = json.loads((run / "metrics.json").read_text())
    assert on_disk["mae_ft"] == pytest.approx(metrics["mae_ft"])
    head = (run / "predictions.csv").read_text().splitlines()
    assert head[0].endswith(",speed_read_mph") and len(head) == metrics["n_windows"] + 1
    assert all(float(r.rsplit(",", 1)[1]) > 0 for r in head[1:])


def test_every_command_that_takes_a_run_takes_the_trackers(tracker_run, tmp_path):
    data, other, run, metrics = tracker_run
    res = _cli("evaluate", run, "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["mae_ft"] == pytest.approx(metrics["mae_ft"])
    res = _cli("evaluate", run, "--data", other, "--out", tmp_path / "ext", "--json")
    assert res.exit_code == 0, res.output
    ext = json.loads(res.stdout)
    assert ext["protocol"] == "external" and ext["n_sessions"] == 12
    assert (tmp_path / "ext" / "predictions.csv").is_file()

    session = other / "brake_data_csv" / "session_00.csv"
    res = _cli("predict", run, session, "--json")
    assert res.exit_code == 0, res.output
    windows = json.loads(res.stdout)["windows"]
    assert windows and all(np.isfinite(w["prediction_ft"]) for w in windows)

    res = _cli("stream", run, input=session.read_text())
    assert res.exit_code == 0, res.output
    lines = [json.loads(x) for x in res.stdout.splitlines()]
    assert lines and all("estimate_ft" in x and "vehicle" in x for x in lines)

    res = _cli("check-vehicle", run, other, "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["windows"] > 0

    res = _cli("export", run)
    assert res.exit_code == 0 and "already served torch-free" in res.stdout
    assert not (run / "model.onnx").exists()

    res = _cli("report", run, "--out", tmp_path / "page.html")
    assert res.exit_code == 0, res.output
    page = (tmp_path / "page.html").read_text()
    assert "ordertrack" in page and "nominal_speed" in page and "data:image/png;base64" in page


def test_calibrate_takes_the_trackers_run(tracker_run, tmp_path):
    import shutil

    _, other, run, _ = tracker_run
    mine = Path(shutil.copytree(run, tmp_path / "run"))
    res = _cli("calibrate", mine, "--data", other, "--json")
    assert res.exit_code == 0, res.output
    cal = json.loads((mine / "calibration.json").read_text())
    assert set(cal["half_width_ft"]) == {"asphalt", "concrete"}


# ---- bad input on the contract's paths ------------------------------------------------


def test_a_run_of_an_unknown_model_is_one_line(tracker_run, tmp_path):
    import shutil

    _, _, run, _ = tracker_run
    bad = Path(shutil.copytree(run, tmp_path / "run"))
    meta = json.loads((bad / "run.json").read_text())
    meta["spec"]["model"] = "no_such_model"
    (bad / "run.json").write_text(json.dumps(meta))
    err = _one_line_error(_cli("evaluate", bad))
    assert "no_such_model" in err


@pytest.mark.parametrize("damage", [b"", b"PK\x03\x04 truncated", "flip"])
def test_a_damaged_model_file_in_a_run_is_one_line(tracker_run, tmp_path, damage):
    import shutil

    _, other, run, _ = tracker_run
    bad = Path(shutil.copytree(run, tmp_path / "run"))
    blob = (bad / "model.npz").read_bytes()
    if damage == "flip":  # a bit flipped in the middle of the zip
        i = len(blob) // 2
        damage = blob[:i] + bytes([blob[i] ^ 0xFF]) + blob[i + 1 :]
    (bad / "model.npz").write_bytes(damage)
    before = sorted(p.name for p in bad.iterdir())
    for args in (("predict", bad, other / "brake_data_csv" / "session_00.csv"), ("evaluate", bad)):
        _one_line_error(_cli(*args))
    assert sorted(p.name for p in bad.iterdir()) == before  # nothing written beside it


def _subset(src: Path, dst: Path, keep) -> Path:
    """A copy of a data set with only the data_entry.csv rows ``keep(row)`` accepts."""
    import shutil

    shutil.copytree(src, dst)
    lines = (dst / "data_entry.csv").read_text().splitlines()
    rows = [lines[0]] + [r for r in lines[1:] if keep(r)]
    (dst / "data_entry.csv").write_text("\n".join(rows) + "\n")
    return dst


def test_train_refuses_what_the_tracker_cannot_fit(tracker_run, tmp_path):
    data, _, _, _ = tracker_run
    one_surface = _subset(data, tmp_path / "asphalt", lambda r: r.endswith(",asphalt"))
    out = tmp_path / "r1"
    err = _one_line_error(_cli("train", one_surface, "--folds", "2", "--out", out, "--quiet"))
    assert "two surfaces" in err and not out.exists()
    # one session of concrete: a fold's training has at most one on that surface
    first = {"seen": False}

    def keep(row):
        if row.endswith(",concrete"):
            if first["seen"]:
                return False
            first["seen"] = True
        return True

    one_session = _subset(data, tmp_path / "onecon", keep)
    out = tmp_path / "r2"
    err = _one_line_error(_cli("train", one_session, "--folds", "2", "--out", out, "--quiet"))
    assert "concrete" in err and not out.exists()
    # ordertrack+speed without a speed channel
    out = tmp_path / "r3"
    err = _one_line_error(_cli("train", data, "--model", "ordertrack+speed", "--out", out))
    assert "measured_speed_mph" in err and not out.exists()
    # a network's training option
    out = tmp_path / "r4"
    err = _one_line_error(_cli("train", data, "--epochs", "3", "--out", out))
    assert "tracker" in err and "epochs" in err and not out.exists()


# ---- the estimator --------------------------------------------------------------------


@pytest.fixture(scope="module")
def windows():
    """Windows, labels and metadata of a small synthetic car (see tests/test_ordertrack.py)."""
    from test_ordertrack import _car, _sessions

    rng = np.random.default_rng(3)
    X, y, g, s, vnom, _ = _sessions(rng, _car(rng), 10, windows=3)
    return X, y, g, s, vnom / 0.44704


def test_the_estimator_fits_saves_and_loads_the_tracker(windows, tmp_path):
    from brakedist.estimator import BrakeDistanceRegressor

    X, y, g, s, v = windows
    est = BrakeDistanceRegressor(model="ordertrack").fit(X, y, groups=g, surface=s, speed_mph=v)
    pred = est.predict(X)
    assert pred.shape == y.shape and np.isfinite(pred).all()
    # a broken fit would be nowhere near: well under the mean predictor on its own windows
    assert np.abs(pred - y).mean() < 0.5 * np.abs(y - y.mean()).mean()
    path = est.save(tmp_path / "model.npz")
    again = BrakeDistanceRegressor.load(path)
    assert again.model == "ordertrack" and again.length_ == X.shape[2]
    np.testing.assert_array_equal(again.predict(X), pred)
    # A file is told by its bytes, not its name: a tracker saved as .bin loads as one.
    renamed = BrakeDistanceRegressor.load(est.save(tmp_path / "model.bin"))
    np.testing.assert_array_equal(renamed.predict(X), pred)
    with pytest.raises(InputError, match="surface"):
        BrakeDistanceRegressor(model="ordertrack").fit(X, y, groups=g, speed_mph=v)
    with pytest.raises(InputError, match="network"):
        BrakeDistanceRegressor(model="linear").fit(X, y, groups=g, surface=s)


def test_cross_val_score_routes_the_metadata(windows):
    """With routing on, cross_val_score hands each fold's metadata to fit: its scores are
    those of fitting fold by fold by hand with the same slices of the metadata."""
    import sklearn
    from sklearn.model_selection import GroupKFold, cross_val_score

    from brakedist.estimator import BrakeDistanceRegressor

    X, y, g, s, v = windows
    cv = GroupKFold(n_splits=3)
    with sklearn.config_context(enable_metadata_routing=True):
        scores = cross_val_score(
            BrakeDistanceRegressor(model="ordertrack"),
            X,
            y,
            cv=cv,
            scoring="neg_mean_absolute_error",
            params={"groups": g, "surface": s, "speed_mph": v},
        )
    by_hand = []
    for tr, te in cv.split(X, y, g):
        est = BrakeDistanceRegressor(model="ordertrack")
        est.fit(X[tr], y[tr], groups=g[tr], surface=s[tr], speed_mph=v[tr])
        by_hand.append(-np.abs(est.predict(X[te]) - y[te]).mean())
    np.testing.assert_allclose(scores, by_hand, rtol=1e-12)
    assert np.isfinite(scores).all()


# scikit-learn's own checks. For an estimator whose input tags say 3D only (windows of
# three axes), parametrize_with_checks yields the checks that need no data and skips the
# rest, which build 2D tabular X (and a tracker cannot fit without its metadata); the API
# checks below that need no data are run by name as well.
API_CHECKS = (
    "check_no_attributes_set_in_init",
    "check_parameters_default_constructible",
    "check_get_params_invariance",
    "check_set_params",
    "check_estimator_repr",
    "check_estimators_unfitted",
    "check_do_not_raise_errors_in_init_or_set_params",
    "check_mixin_order",
)
#: Checks that fit 2D tabular X ((n, 3) or (n, 2)), which windows of three axes cannot be.
CANNOT_APPLY = (
    "check_dict_unchanged",
    "check_dont_overwrite_parameters",
    "check_fit_check_is_fitted",
)


def _estimators():
    from brakedist.estimator import BrakeDistanceRegressor

    return [BrakeDistanceRegressor(model="ordertrack"), BrakeDistanceRegressor(model="linear")]


def _sklearn_checks():
    from sklearn.utils.estimator_checks import parametrize_with_checks

    return parametrize_with_checks(_estimators())


@_sklearn_checks()
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


@pytest.mark.parametrize("name", API_CHECKS)
@pytest.mark.parametrize("which", [0, 1])
def test_sklearn_api_checks_by_name(name, which):
    from sklearn.utils import estimator_checks as ec

    est = _estimators()[which]
    getattr(ec, name)(type(est).__name__, est)


def test_the_checks_that_cannot_apply_still_fail_for_that_reason():
    """Each listed check fails on the 2D data it builds, not on something else; and the
    estimator's input tags say 3D only, which is why scikit-learn's own run skips them."""
    from sklearn.utils import estimator_checks as ec

    for est in _estimators():
        tags = est.__sklearn_tags__().input_tags
        assert tags.three_d_array and not tags.two_d_array, tags
    for name in CANNOT_APPLY:
        with pytest.raises(InputError, match=r"X must have shape \(n_cases, 3, n_timepoints\)"):
            getattr(ec, name)("BrakeDistanceRegressor", _estimators()[0])


def test_ordertrack_speed_runs_with_a_speed_channel(tracker_run, tmp_path):
    """ordertrack+speed fits where data_entry.csv has measured_speed_mph; predict and stream
    then need the session's measured speed, and say so in one line without it."""
    import shutil

    data, other, _, _ = tracker_run
    ds = Path(shutil.copytree(data, tmp_path / "with_speed"))
    lines = (ds / "data_entry.csv").read_text().splitlines()
    head = lines[0].split(",")
    i = head.index("speed_mph")
    rows = [lines[0] + ",measured_speed_mph"]
    rows += [r + f",{float(r.split(',')[i]) * 1.01:.3f}" for r in lines[1:]]
    (ds / "data_entry.csv").write_text("\n".join(rows) + "\n")
    run = tmp_path / "run"
    res = _cli("train", ds, "--model", "ordertrack+speed", "--out", run, "--quiet", "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["model"] == "ordertrack+speed"
    assert "measured_speed" in json.loads(res.stdout)["references"]
    session = other / "brake_data_csv" / "session_00.csv"
    err = _one_line_error(_cli("predict", run, session))
    assert "--speed-mph" in err
    res = _cli("predict", run, session, "--speed-mph", "20", "--json")
    assert res.exit_code == 0, res.output
    res = _cli("stream", run, "--speed-mph", "20", input=session.read_text())
    assert res.exit_code == 0 and res.stdout.strip(), res.output


@pytest.mark.parametrize(
    ("surface", "match"),
    [
        (["asphalt", None, "concrete"], "missing"),
        (np.array(["asphalt", float("nan"), "concrete"], dtype=object), "missing"),
        (np.array([0.0, np.nan, 1.0]), "missing"),
        (["asphalt", "", "concrete"], "empty name"),
    ],
)
def test_a_surface_not_recorded_is_one_line_not_a_surface_named_nan(surface, match):
    from brakedist.models.contract import WindowMeta

    with pytest.raises(InputError, match=match):
        WindowMeta.of(3, surface=surface)
    # Integer codes are names like any other (the fit names them "0", "1").
    assert WindowMeta.of(3, surface=[0, 1, 0]).surface.tolist() == ["0", "1", "0"]
