"""BrakeDistanceRegressor: scikit-learn's contract, save/load, the input contract, README."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.model_selection import GroupKFold, cross_val_score

import brakedist
from brakedist.data.dataset import load_dataset
from brakedist.errors import InputError
from brakedist.estimator import BrakeDistanceRegressor, _validation_split
from brakedist.predict import predict_session

README = Path(__file__).resolve().parents[1] / "README.md"
FAST = {"preset": "quick", "max_epochs": 1}


@pytest.fixture(scope="module")
def arrays(_tiny_template: Path, tmp_path_factory: pytest.TempPathFactory):
    """(X, y, groups) of the tiny data set: 12 sessions, 36 windows of 6288 samples."""
    # Module scope runs before the per-test cache fixture: name a private cache here.
    ds = load_dataset(_tiny_template, cache_dir=tmp_path_factory.mktemp("est-cache"))
    # hop = length: half the default windows, half the training time.
    return brakedist.windows(ds, 6288, hop=6288)


@pytest.fixture(scope="module")
def fitted(arrays) -> BrakeDistanceRegressor:
    X, y, g = arrays
    return BrakeDistanceRegressor(**FAST).fit(X, y, groups=g)


def test_import_is_cheap_and_names_resolve():
    # A fresh interpreter (this one has torch loaded already); the data helpers need no
    # torch either.
    code = (
        "import sys, brakedist; assert 'torch' not in sys.modules; "
        "brakedist.windows, brakedist.load_dataset, brakedist.simulate; "
        "assert 'torch' not in sys.modules, 'torch imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
    assert brakedist.BrakeDistanceRegressor is BrakeDistanceRegressor
    assert set(brakedist.__all__) <= set(dir(brakedist))
    with pytest.raises(AttributeError):
        brakedist.no_such_name  # noqa: B018


def test_windows_shapes_and_groups(arrays):
    X, y, g = arrays
    # 12 sessions x ((25000 - 6288) // 6288 + 1 = 3) windows.
    assert X.shape == (36, 3, 6288) and X.dtype == np.float32
    assert y.shape == g.shape == (36,)
    assert np.unique(g).tolist() == list(range(12))
    # One label per session: every window carries its session's label.
    for s in range(12):
        assert len(set(y[g == s].tolist())) == 1


def test_cross_val_score_with_group_kfold(arrays):
    X, y, g = arrays
    est = BrakeDistanceRegressor(**FAST)
    scores = cross_val_score(
        est,
        X,
        y,
        groups=g,
        cv=GroupKFold(2),
        scoring="neg_mean_absolute_error",
        params={"groups": g},
    )
    assert scores.shape == (2,) and np.isfinite(scores).all() and (scores < 0).all()
    # Against the mean predictor on the same folds: a fitted model is not far off it (one
    # that predicts the wrong scale, or ignores its training labels, is).
    for score, (tr, te) in zip(-scores, GroupKFold(2).split(X, y, g), strict=True):
        mean_predictor = float(np.abs(y[te] - y[tr].mean()).mean())
        assert score < 1.5 * mean_predictor, (score, mean_predictor)
    assert not hasattr(est, "module_")  # scikit-learn fitted clones, not the original


def test_clone_and_params():
    est = BrakeDistanceRegressor(model="linear", length=6288, seed=3, model_kwargs={"a": 1})
    c = clone(est)
    assert c is not est and c.get_params() == est.get_params()
    assert c.model_kwargs is not est.model_kwargs  # clone deep-copies parameters
    c.set_params(max_epochs=4, preset="quick")
    assert (c.max_epochs, c.preset, est.max_epochs) == (4, "quick", None)
    with pytest.raises(ValueError):
        c.set_params(no_such_param=1)
    assert "seed=3" in repr(est)


def test_fit_returns_self_and_sets_attributes(arrays, fitted):
    X, _, _ = arrays
    assert fitted.length_ == 6288 and fitted.n_epochs_ == 1 and fitted.best_epoch_ == 0
    assert np.isfinite(fitted.best_val_mae_)
    # The normaliser is the training cases' own: near the tiny set's offsets (15-25 mg).
    assert all(0.01 < m < 0.03 for m in fitted.normalizer_.mean)
    pred = fitted.predict(X)
    assert pred.shape == (36,) and pred.dtype == np.float64 and np.isfinite(pred).all()


def test_save_load_predicts_identically(arrays, fitted, tmp_path: Path):
    X, _, _ = arrays
    path = fitted.save(tmp_path / "model.ckpt")
    same = BrakeDistanceRegressor.load(path)
    assert same.get_params() == fitted.get_params()
    assert np.array_equal(same.predict(X), fitted.predict(X))
    assert same.length_ == fitted.length_ and same.normalizer_ == fitted.normalizer_
    assert same.best_val_mae_ == pytest.approx(fitted.best_val_mae_)
    # The slimmed file holds no optimiser or loop state.
    raw = torch.load(path, weights_only=True)
    assert "optimizer_states" not in raw and raw["brakedist"]["estimator"]["format"] == 1
    # A file is told by its bytes, not its name: a checkpoint named .npz is still one.
    misnamed = BrakeDistanceRegressor.load(fitted.save(tmp_path / "model.npz"))
    assert np.array_equal(misnamed.predict(X), fitted.predict(X))


def test_saved_model_serves_the_cli_predict(fitted, tiny_dataset: Path, tmp_path: Path):
    path = fitted.save(tmp_path / "m.ckpt")
    ds = load_dataset(tiny_dataset)
    e = ds.entries[0]
    res = predict_session(
        path, tiny_dataset / "brake_data_csv" / e.file, start=e.valid_start, stop=e.valid_stop
    )
    X, _, g = brakedist.windows(ds, 6288)
    want = fitted.predict(X[g == 0])
    got = np.array([w["prediction_ft"] for w in res["windows"]])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-4)


def test_load_refuses_code_and_foreign_files(tmp_path: Path):
    evil = tmp_path / "evil.ckpt"
    torch.save({"brakedist": {}, "state_dict": {}, "x": Path("p")}, evil)  # a non-weight global
    with pytest.raises(InputError, match="refused"):
        BrakeDistanceRegressor.load(evil)
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError):
        BrakeDistanceRegressor.load(junk)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda X, y: (X[:, :2], y), "shape"),  # two channels
        (lambda X, y: (X[:, 0], y), "shape"),  # 2D
        (lambda X, y: (X, y[:-1]), "y must have shape"),
        (lambda X, y: (np.where(np.arange(X.shape[2]) == 5, np.nan, X), y), "NaN"),
        (lambda X, y: (X, -y), "positive"),
        (lambda X, y: (X.astype(str), y), "real numbers"),
    ],
)
def test_fit_refuses_bad_input(arrays, make, match):
    X, y, _ = arrays
    Xb, yb = make(X[:8], y[:8])
    with pytest.raises(InputError, match=match):
        BrakeDistanceRegressor(**FAST).fit(Xb, yb)


def test_fit_refuses_bad_settings(arrays):
    X, y, g = arrays
    with pytest.raises(InputError, match="length=1000"):
        BrakeDistanceRegressor(length=1000, **FAST).fit(X, y)
    with pytest.raises(InputError, match="unknown model"):
        BrakeDistanceRegressor(model="nope", **FAST).fit(X, y)
    with pytest.raises(InputError, match="preset"):
        BrakeDistanceRegressor(preset="nope").fit(X, y)
    with pytest.raises(InputError, match="one session"):
        BrakeDistanceRegressor(**FAST).fit(X, y, groups=np.zeros(len(y)))
    with pytest.raises(InputError, match="sample_rate"):
        BrakeDistanceRegressor(sample_rate=0, **FAST).fit(X, y)


def test_predict_refuses_bad_input(arrays, fitted):
    X, _, _ = arrays
    with pytest.raises(NotFittedError):
        BrakeDistanceRegressor().predict(X)
    with pytest.raises(InputError, match="shape"):
        fitted.predict(X[:, :, :, None])
    with pytest.raises(InputError, match="shape"):
        fitted.predict(X.transpose(0, 2, 1))  # (n, L, 3): channels last
    with pytest.raises(NotFittedError):
        BrakeDistanceRegressor().save("never.ckpt")


def test_validation_split_keeps_sessions_whole():
    g = np.repeat(np.arange(10), 5)
    tr, va = _validation_split(len(g), g, 0.2, seed=0)
    assert set(g[tr]).isdisjoint(g[va]) and len(set(g[va])) == 2
    assert sorted(np.concatenate([tr, va]).tolist()) == list(range(50))
    tr2, va2 = _validation_split(50, None, 0.2, seed=0)
    assert len(va2) == 10 and len(tr2) == 40
    assert np.array_equal(_validation_split(50, g, 0.2, 0)[1], va)  # seeded


def test_readme_python_example_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
):
    text = README.read_text()
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the Python API section is one example (the tracker's: docs/)"
    monkeypatch.chdir(tmp_path)
    # In this process (torch is loaded already): the code exactly as the README shows it;
    # it turns metadata routing on, which is scikit-learn's global setting: restored after.
    import sklearn

    with sklearn.config_context():
        exec(compile(blocks[0], str(README), "exec"), {"__name__": "__readme__"})
    out = capsys.readouterr().out
    assert re.search(r"MAE on held-out sessions: \d+\.\d ft", out), out
    assert (tmp_path / "ordertrack.npz").is_file() and (tmp_path / "data/small").is_dir()
