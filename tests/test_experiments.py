"""Training, evaluation, prediction and the reproduction, end to end through the CLI."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from brakedist.cli import app

runner = CliRunner()

METRIC_KEYS = {
    "model",
    "protocol",
    "mae_ft",
    "rmse_ft",
    "p95_abs_err_ft",
    "by_surface",
    "by_speed_mph",
    "n_sessions",
    "n_windows",
    "per_session",
}


def cli(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def assert_one_line_error(result, *needles: str) -> None:
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1, result.output
    assert "Traceback" not in result.output
    for n in needles:
        assert n in lines[0], lines[0]


def train(ds: Path, out: Path, *extra: str, model: str = "specnet", epochs: int = 1):
    return cli(
        "train",
        ds,
        "--model",
        model,
        "--preset",
        "quick",
        "--epochs",
        epochs,
        "--quiet",
        "--out",
        out,
        *extra,
    )


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    """One quick specnet run on the tiny data set (shared by the read-only tests)."""
    from conftest import write_tiny_dataset

    root = tmp_path_factory.mktemp("trained")
    ds = write_tiny_dataset(root / "tiny")
    run = root / "run"
    res = train(ds, run)
    assert res.exit_code == 0, res.output
    return ds, run


def test_train_writes_the_run_folder(trained):
    ds, run = trained
    for name in (
        "run.json",
        "best.ckpt",
        "last.ckpt",
        "curves.csv",
        "metrics.json",
        "predictions.csv",
    ):
        assert (run / name).is_file(), name
    m = json.loads((run / "metrics.json").read_text())
    assert METRIC_KEYS <= set(m)
    assert m["protocol"] == "session" and m["model"] == "specnet"
    with open(run / "predictions.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == m["n_windows"] > 0
    assert len({r["file"] for r in rows}) == m["n_sessions"]
    # Session protocol: no test file was a training or validation file.
    from brakedist.data import load_dataset
    from brakedist.runfolder import load_run, split_for

    spec, _ = load_run(run)
    split = split_for(load_dataset(ds), spec)
    seen = set(split.sessions("train")) | set(split.sessions("val"))
    test_files = {r["file"] for r in rows}
    assert not test_files & {load_dataset(ds).entries[i].file for i in seen}


def test_train_is_deterministic(trained, tmp_path):
    ds, run = trained
    again = tmp_path / "again"
    assert train(ds, again).exit_code == 0
    a = json.loads((run / "metrics.json").read_text())
    b = json.loads((again / "metrics.json").read_text())
    assert a["mae_ft"] == b["mae_ft"] and a["rmse_ft"] == b["rmse_ft"]
    assert (run / "curves.csv").read_text() == (again / "curves.csv").read_text()


def test_resume_continues_to_the_same_result(tiny_dataset, tmp_path):
    straight, split_run = tmp_path / "straight", tmp_path / "resumed"
    assert train(tiny_dataset, straight, epochs=2).exit_code == 0
    assert train(tiny_dataset, split_run, epochs=1).exit_code == 0  # "interrupted" after 1
    res = train(tiny_dataset, split_run, "--resume", epochs=2)
    assert res.exit_code == 0, res.output
    a = json.loads((straight / "metrics.json").read_text())
    b = json.loads((split_run / "metrics.json").read_text())
    assert a["epochs_run"] == b["epochs_run"] == 2
    assert a["mae_ft"] == pytest.approx(b["mae_ft"], abs=1e-6)


def test_evaluate_on_another_data_set_scores_every_session(trained, tmp_path):
    ds, run = trained
    res = cli("evaluate", run, "--data", ds, "--out", tmp_path / "ext", "--quiet")
    assert res.exit_code == 0, res.output
    m = json.loads((tmp_path / "ext" / "metrics.json").read_text())
    assert m["n_sessions"] == 12 and m["protocol"] == "external"
    own = json.loads((run / "metrics.json").read_text())
    assert own["n_sessions"] < 12  # without --data only the test sessions


def test_evaluate_on_another_data_set_keeps_the_runs_own_results(trained):
    ds, run = trained
    before = (run / "metrics.json").read_text()
    res = cli("evaluate", run, "--data", ds, "--quiet")
    assert res.exit_code == 0, res.output
    assert (run / "metrics.json").read_text() == before
    m = json.loads((run / "external" / ds.name / "metrics.json").read_text())
    assert m["n_sessions"] == 12


def test_train_rejects_a_length_the_model_cannot_take(tiny_dataset, tmp_path):
    res = cli(
        "train",
        tiny_dataset,
        "--model",
        "resnet1d_gap",
        "--length",
        8,
        "--quiet",
        "--out",
        tmp_path / "r",
    )
    assert_one_line_error(res, "cannot take windows of 8")


def test_evaluate_rebuilds_the_same_test_split(trained, tmp_path):
    ds, run = trained
    res = cli("evaluate", run, "--out", tmp_path / "own", "--quiet")
    assert res.exit_code == 0, res.output
    a = json.loads((run / "metrics.json").read_text())
    b = json.loads((tmp_path / "own" / "metrics.json").read_text())
    assert a["mae_ft"] == pytest.approx(b["mae_ft"], abs=1e-5)
    assert a["n_windows"] == b["n_windows"]


def _session_csv(path: Path, n: int, fs: float, nan_row: int | None = None) -> Path:
    from brakedist.data.writer import write_session_csv

    x = np.random.default_rng(1).normal(0, 0.01, (n, 3)).astype(np.float32)
    write_session_csv(path, x, fs)
    if nan_row is not None:
        lines = path.read_text().splitlines()
        parts = lines[nan_row].split(",")
        parts[2] = "nan"
        lines[nan_row] = ",".join(parts)
        path.write_text("\n".join(lines) + "\n")
    return path


def test_predict_gives_one_prediction_per_window(trained, tmp_path):
    _, run = trained
    csv_path = _session_csv(tmp_path / "s.csv", 20000, 25000.0)
    res = cli("predict", run, csv_path, "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["window_length"] == 6288
    assert len(out["windows"]) == (20000 - 6288) // 3144 + 1
    assert all(np.isfinite(w["prediction_ft"]) for w in out["windows"])
    res = cli("predict", run, csv_path, "--start", 1000, "--stop", 1000 + 6288, "--json")
    assert [w["start"] for w in json.loads(res.output)["windows"]] == [1000]


@pytest.mark.parametrize(
    "case, needle",
    [("rate", "trained at 25000 Hz"), ("short", "shorter than one window"), ("nan", "row")],
)
def test_predict_bad_input_exits_2(trained, tmp_path, case, needle):
    _, run = trained
    extra: list = []
    if case == "rate":
        path = _session_csv(tmp_path / "s.csv", 20000, 20000.0)
    elif case == "short":
        path = _session_csv(tmp_path / "s.csv", 20000, 25000.0)
        extra = ["--start", 0, "--stop", 1000]
    else:
        path = _session_csv(tmp_path / "s.csv", 20000, 25000.0, nan_row=500)
    assert_one_line_error(cli("predict", run, path, *extra), "s.csv", needle)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--model", "nosuch"], "nosuch"),
        (["--model", "linear", "--protocol", "shuffle"], "--protocol"),
        (["--model", "linear", "--fold", "9"], "fold"),
        (["--model", "linear", "--preset", "fastest"], "fastest"),
    ],
)
def test_train_bad_input_exits_2(tiny_dataset, tmp_path, args, needle):
    res = cli("train", tiny_dataset, *args, "--quiet", "--out", tmp_path / "r")
    assert_one_line_error(res, needle)


def test_train_missing_data_set_exits_2(tmp_path):
    res = cli(
        "train", tmp_path / "nowhere", "--model", "linear", "--quiet", "--out", tmp_path / "r"
    )
    assert_one_line_error(res, "nowhere")


def test_reproduce_quick_end_to_end(quick_reproduction):
    """Simulates a small set, sweeps, trains every model under both protocols, writes tables."""
    out, code, output = quick_reproduction
    assert code == 0, output
    results = json.loads((out / "results.json").read_text())
    pairs = {(r["model"], r["protocol"]) for r in results["rows"]}
    for model in (
        "mean",
        "nominal_speed",
        "oracle",
        "linear",
        "resnet1d",
        "resnet2d",
        "specnet",
        "physnet",
        "ours_ensemble",
        "ordertrack",
        "minirocket",
    ):
        for protocol in ("paper", "session"):
            assert (model, protocol) in pairs
    session_rows = [r for r in results["rows"] if r["protocol"] == "session"]
    assert all(r["n_folds"] == 2 for r in session_rows)
    md = (out / "results.md").read_text()
    assert "3.79" in md and "3.19" in md and results["leak"] in md
    # Every section, even in the quick profile: fresh sessions, speed error, robustness.
    assert "## Fresh sessions of the same car" in md and "## Where it breaks" in md
    assert "Speed estimate of `ordertrack`" in md
    fresh = results["fresh"]
    assert fresh["seed"] != results["seed"] and fresh["car_seed"] == results["seed"]
    fresh_models = {r["model"] for r in fresh["rows"]}
    assert {"oracle", "nominal_speed", "ordertrack", "minirocket", "resnet1d"} <= fresh_models
    assert "resnet2d" not in fresh_models  # its windows are 10,000 samples, not these
    for r in fresh["rows"]:
        assert r["mae_ci"][0] <= r["mae_ft"] <= r["mae_ci"][1]
    # The speed error split into the common scale (with the tracker's stated uncertainty)
    # and the rest; the rest is no larger than the whole (up to the log-vs-linear fit).
    (ot,) = [r for r in fresh["rows"] if r["model"] == "ordertrack"]
    assert ot["speed_scale_se_pct"] > 0
    assert 0 <= ot["speed_rmse_rescaled_mph"] <= 1.05 * ot["speed_rmse_mph"]
    assert "common scale error of" in md
    assert [r["name"] for r in results["robustness"]] == ["baseline", "asphalt tread absent"]
    # The fallback's own ceiling beside each row: every window on the coarse speed.
    assert all(r["mae_ft"]["coarse_only"] > 0 for r in results["robustness"])
    assert "coarse only (ft)" in md
    assert (out / "runs" / "ordertrack" / "session" / "fold0" / "model.npz").is_file()
    # No fresh session is a training session: none of their signals coincide.
    from brakedist.data import load_dataset

    train, fresh_ds = load_dataset(out / "data"), load_dataset(out / "fresh_data")
    heads = {train.signal(i)[:2000].tobytes() for i in range(train.n_sessions)}
    assert not heads & {fresh_ds.signal(i)[:2000].tobytes() for i in range(fresh_ds.n_sessions)}
    assert (out / "sweep" / "sweep.png").stat().st_size > 1000
    paper_rows = [r for r in results["sweep"]["rows"] if r["protocol"] == "paper"]
    best = min(paper_rows, key=lambda r: r["val_mae_ft"])
    assert results["sweep"]["chosen_length"] == best["length"]
    # The oracle is the floor: on the session protocol every fitted row (trained for one
    # epoch, or fitted in seconds) stays above it; and the mean predictor is worse than the
    # nominal-speed table.
    by = {(r["model"], r["protocol"]): r for r in results["rows"]}
    oracle = by[("oracle", "session")]["mae_ft_mean"]
    fitted = [r for r in session_rows if r["kind"] != "reference"]
    assert len(fitted) >= 5
    assert all(r["mae_ft_mean"] > oracle for r in fitted), [
        (r["model"], r["mae_ft_mean"]) for r in fitted if r["mae_ft_mean"] <= oracle
    ]
    assert by[("mean", "session")]["mae_ft_mean"] > by[("nominal_speed", "session")]["mae_ft_mean"]


def test_reproduce_unknown_profile_exits_2(tmp_path):
    assert_one_line_error(cli("reproduce", "--profile", "huge", "--out", tmp_path), "huge")


def test_models_json_lists_every_registered_model():
    from brakedist.models.registry import model_names

    res = cli("models", "--json")
    assert res.exit_code == 0
    rows = json.loads(res.output)
    assert [r["name"] for r in rows] == model_names()
    r1 = next(r for r in rows if r["name"] == "resnet1d")
    assert r1["n_params"] == 67041 and abs(r1["macs"] / 69.6e6 - 1) < 0.01


@pytest.mark.slow  # numba compiles MiniRocket's kernels first: 31 s in a fresh CI run
def test_the_peer_predicts_bit_for_bit_alike_on_one_thread_and_on_two(monkeypatch):
    pytest.importorskip("aeon")
    from brakedist import pool
    from brakedist.experiments import peer

    rng = np.random.default_rng(0)
    x = rng.normal(size=(24, 3, 400))
    y = x[:, 0, :50].sum(1)
    preds = []
    for n in (1, 2):
        monkeypatch.setattr(pool.os, "cpu_count", lambda n=n: n)  # pool.default_workers
        model = peer.fit_peer_on(x, y, seed=0)
        assert model.n_jobs == n
        preds.append(peer.peer_predict(model, x[:6]))
    assert np.array_equal(preds[0], preds[1])
