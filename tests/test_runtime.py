"""The torch-free runtime: an exported model predicts as its run does, with no torch at all."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from brakedist.cli import app  # noqa: E402
from brakedist.deploy.runtime import load_predictor  # noqa: E402
from brakedist.errors import InputError  # noqa: E402

pytestmark = pytest.mark.onnx
runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> tuple[Path, Path, Path]:
    """(run, MODEL.onnx, a session CSV longer than the training windows' spans)."""
    from conftest import write_tiny_dataset

    root = tmp_path_factory.mktemp("rt")
    ds = write_tiny_dataset(root / "tiny")
    run = root / "run"
    res = runner.invoke(
        app,
        [
            "train",
            str(ds),
            "--model",
            "resnet1d_gap",
            "--preset",
            "quick",
            "--epochs",
            "1",
            "--quiet",
            "--out",
            str(run),
        ],
    )
    assert res.exit_code == 0, res.output
    model = root / "m" / "model.onnx"
    res = runner.invoke(app, ["export", str(run), "--out", str(model), "--quiet"])
    assert res.exit_code == 0, res.output
    return run, model, ds / "brake_data_csv" / "session_00.csv"


def test_every_kind_of_predictor_offers_the_one_protocol(exported, tmp_path):
    """An ONNX file, a run and a tracker file answer the same calls (flags, the vehicle
    check, a measured speed): the consumers never ask which kind they hold."""
    run, model, _ = exported
    _saved_tracker(tmp_path)
    tracker = load_predictor(tmp_path / "model.npz")
    for pred in (load_predictor(model), load_predictor(run)):
        L = pred.contract.window_length
        x = np.zeros((2, 3, L), np.float32)
        d, flags = pred.predict_flagged(x)
        np.testing.assert_array_equal(d, pred.predict(x))
        assert flags == [[], []]
        assert pred.watch_vehicle(L // 2) is None  # a network has no vehicle check
        with pytest.raises(InputError, match="reads the window only"):
            pred.use_measured_speed(9.0)
    monitor = tracker.watch_vehicle(64)
    assert monitor is not None and tracker.monitor is monitor
    assert tracker.watch_vehicle(None) is None and tracker.monitor is None


def _predict_json(*args) -> dict:
    res = runner.invoke(app, ["predict", *map(str, args), "--json"])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def _assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in ("file", "window_length", "sample_rate"):
        assert a[k] == b[k]
    assert [w["start"] for w in a["windows"]] == [w["start"] for w in b["windows"]]
    pa = np.array([w["prediction_ft"] for w in a["windows"]])
    pb = np.array([w["prediction_ft"] for w in b["windows"]])
    assert len(pa) >= 3 and pa.std() > 1e-3  # windows that differ, so the check can fail
    assert np.abs(pa - pb).max() <= 1e-3
    assert abs(a["median_ft"] - b["median_ft"]) <= 1e-3


def test_onnx_predict_json_matches_the_run(exported):
    run, model, csv = exported
    _assert_same(_predict_json(model, csv), _predict_json(run, csv))
    a = _predict_json(model, csv, "--start", 100, "--stop", 100 + 6288 * 2)
    _assert_same(a, _predict_json(run, csv, "--start", 100, "--stop", 100 + 6288 * 2))
    assert a["windows"][0]["start"] == 100


def test_the_onnx_path_imports_no_torch(exported):
    _, model, csv = exported
    code = (
        "import sys, json\n"
        "import brakedist.cli\n"
        "from brakedist.deploy.runtime import load_predictor, predict_file\n"
        f"r = predict_file(load_predictor({str(model)!r}), {str(csv)!r})\n"
        "heavy = sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'lightning'})\n"
        "print(json.dumps({'n': len(r['windows']), 'heavy': heavy}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    res = json.loads(out.stdout)
    assert res["n"] > 0 and res["heavy"] == []


def test_calibration_comes_from_the_sidecar(exported, tmp_path):
    _, model, _ = exported
    assert load_predictor(model).calibration is None  # the run had none
    dst = tmp_path / "c.onnx"
    shutil.copy(model, dst)
    side = json.loads(model.with_suffix(".json").read_text())
    from brakedist.stats.conformal import fit_calibration

    ses = np.repeat(np.arange(6), 2)
    cal = fit_calibration(np.linspace(0.5, 2, 12), ses, ["asphalt"] * 12, (10.0, 40.0))
    side["calibration"] = cal.to_dict()
    dst.with_suffix(".json").write_text(json.dumps(side))
    assert load_predictor(dst).calibration == cal.to_dict()
    side["calibration"] = {"stand_in": 1}  # checked at load: not a calibration
    dst.with_suffix(".json").write_text(json.dumps(side))
    with pytest.raises(InputError, match="c.json: not a brakedist-calibration-1"):
        load_predictor(dst)


def test_bad_model_files_are_one_line(exported, tmp_path):
    _, model, csv = exported
    lone = tmp_path / "lone.onnx"
    shutil.copy(model, lone)
    with pytest.raises(InputError, match="no sidecar"):
        load_predictor(lone)
    side = json.loads(model.with_suffix(".json").read_text())
    side["contract"]["axes"] = ["x", "y", "z"]
    lone.with_suffix(".json").write_text(json.dumps(side))
    with pytest.raises(InputError, match="contract"):
        load_predictor(lone)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    shutil.copy(model.with_suffix(".json"), junk.with_suffix(".json"))
    res = runner.invoke(app, ["predict", str(junk), str(csv)])
    assert res.exit_code == 2 and "Traceback" not in res.output
    pred = load_predictor(model)
    with pytest.raises(InputError, match="6288"):
        pred.predict(np.zeros((2, 3, 100), np.float32))


def _saved_tracker(folder: Path):
    """A tracker fitted on synthetic sessions, saved as folder/model.npz, and its windows."""
    from brakedist.models.ordertrack import OrderTracker
    from test_ordertrack import FS, _car, _sessions

    rng = np.random.default_rng(0)
    amps = _car(rng)
    train = _sessions(rng, amps, 6, windows=2)
    X = train.X
    tracker = OrderTracker(FS).fit(X, train.y, train.meta())
    tracker.save(folder / "model.npz")
    return tracker, X, rng


def test_ordertrack_npz_loads_as_a_predictor(tmp_path):
    tracker, X, _ = _saved_tracker(tmp_path)
    pred = load_predictor(tmp_path / "model.npz")
    assert pred.contract.model == "ordertrack"
    L = pred.contract.window_length
    np.testing.assert_array_equal(pred.predict(X[:4, :, :L]), tracker.predict(X[:4, :, :L]))
    # A folder holding only model.npz (as reproduce writes it) is the same model.
    assert load_predictor(tmp_path).contract.model == "ordertrack"


def _tracker_csv(tmp_path: Path) -> Path:
    """model.npz in tmp_path and a session CSV of four of its car's windows end to end."""
    from test_ordertrack import FS

    _, X, _ = _saved_tracker(tmp_path)
    sig = np.concatenate(list(X[:4]), 1).T
    lines = ["time_s,ax_g,ay_g,az_g"] + [
        f"{i / FS:.6f},{a:.6g},{b:.6g},{c:.6g}" for i, (a, b, c) in enumerate(sig.tolist())
    ]
    csv = tmp_path / "s.csv"
    csv.write_text("\n".join(lines) + "\n")
    return csv


# Run in a child: torch and Lightning cannot be imported there, as in `brakedist[runtime]`.
NO_TORCH = (
    "import sys\n"
    "class Block:\n"
    "    def find_spec(self, name, path=None, target=None):\n"
    "        if name.split('.')[0] in ('torch', 'lightning'):\n"
    "            raise ModuleNotFoundError(f'No module named {name!r}')\n"
    "sys.meta_path.insert(0, Block())\n"
)


def test_an_ordertrack_file_predicts_where_torch_cannot_be_imported(tmp_path):
    """The tracker's modules load without torch (the models package imports its networks
    only when the registry is asked for one), so the runtime extra serves model.npz."""
    csv = _tracker_csv(tmp_path)
    code = NO_TORCH + (
        "import json\n"
        "from brakedist.deploy.runtime import load_predictor, predict_file\n"
        f"r = predict_file(load_predictor({str(tmp_path / 'model.npz')!r}), {str(csv)!r})\n"
        "assert 'torch' not in sys.modules\n"
        "print(json.dumps(r))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    _assert_same(json.loads(out.stdout), _predict_json(tmp_path / "model.npz", csv))
    # The blocker does block: a run folder's network needs torch, and says so.
    bad = subprocess.run(
        [sys.executable, "-c", NO_TORCH + "import brakedist.models.linear\n"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode != 0 and "No module named 'torch'" in bad.stderr


def test_ordertrack_says_when_its_tones_are_not_the_learned_ones(tmp_path):
    """The tracker's own ``ood``/``fallback`` reach the deployed prediction as flags, and
    ``ood_tones`` withholds the interval: the speed is not read, so no width is promised."""
    from brakedist.deploy.intervals import annotate
    from brakedist.deploy.runtime import predict_with_flags
    from brakedist.stats.conformal import Calibration
    from test_ordertrack import FS

    tracker, X, rng = _saved_tracker(tmp_path)
    pred = load_predictor(tmp_path / "model.npz")
    L = pred.contract.window_length
    # The car's own windows, then windows of sensor noise alone (no tones).
    x = np.concatenate([X[:4, :, :L], rng.normal(0, 5e-4, (4, 3, L)).astype(np.float32)])
    det = tracker.predict_details(x)
    out, flags = predict_with_flags(pred, x)
    np.testing.assert_array_equal(out, det["distance_ft"])
    assert [("ood_tones" in f) for f in flags] == det["ood"].tolist()
    assert [("fallback" in f) for f in flags] == det["fallback"].tolist()
    # Noise alone matches the template worse than the car's windows; some fall under the
    # floor (the floor is a 5 % quantile of real matches, so not all of them do).
    assert any("ood_tones" in f for f in flags[4:]) and not any("ood_tones" in f for f in flags[:4])
    cal = Calibration(
        {
            "asphalt": {"80": 1.0, "90": 2.0, "95": 3.0},
            "concrete": {"80": 1.0, "90": 2.0, "95": 3.0},
        },
        {"asphalt": 30, "concrete": 30},
        (0.0, 1000.0),
    ).to_dict()
    notes = annotate(x, out, cal, FS, model_flags=flags)
    for note, f in zip(notes, flags, strict=True):
        assert set(f) <= set(note["flags"])
        assert (note["interval_ft"] is None) == (
            "ood_tones" in note["flags"]
            or any(w in note["flags"] for w in ("nonfinite", "clipped", "flat", "ood_spectrum"))
        )
    assert any(n["interval_ft"] is not None for n in notes[:4])


def _venv_python(venv: Path) -> Path:
    return venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


@pytest.mark.slow
def test_predict_in_a_venv_without_torch(exported, tmp_path):
    """``pip install brakedist[runtime]`` predicts an exported model as the run does, and a
    command that needs torch says in one line which extra to install."""
    run, model, csv = exported
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = _venv_python(venv)
    pip = [str(py), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    # The runtime's dependencies as pyproject.toml lists them (pip's cache or wheels serve
    # them), then brakedist itself without resolving anything more.
    subprocess.run([*pip, "-e", f"{ROOT}[runtime]"], check=True, timeout=900)
    listed = subprocess.run(
        [str(py), "-m", "pip", "list", "--format=json"], capture_output=True, text=True, check=True
    ).stdout
    names = {p["name"].lower() for p in json.loads(listed)}
    assert "onnxruntime" in names and not names & {"torch", "lightning", "pytorch-lightning"}
    exe = venv / "bin" / "brakedist"
    env = {**os.environ, "PYTHONPATH": ""}
    got = subprocess.run(
        [str(exe), "predict", str(model), str(csv), "--json"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert got.returncode == 0, got.stderr
    _assert_same(json.loads(got.stdout), _predict_json(run, csv))
    # An ordertrack model.npz is served there too (NumPy and SciPy only).
    tracker_csv = _tracker_csv(tmp_path)
    got = subprocess.run(
        [str(exe), "predict", str(tmp_path / "model.npz"), str(tracker_csv), "--json"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert got.returncode == 0, got.stderr
    _assert_same(json.loads(got.stdout), _predict_json(tmp_path / "model.npz", tracker_csv))
    for args in (["predict", str(run), str(csv)], ["models"]):
        bad = subprocess.run([str(exe), *args], capture_output=True, text=True, env=env)
        assert bad.returncode == 2, bad.stderr
        lines = [ln for ln in bad.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and "brakedist[train]" in lines[0], bad.stderr


def test_predict_prints_how_many_windows_each_flag_marks(tmp_path):
    """The CLI's summary line counts the windows each flag marks (the tracker's own and the
    signal guards'), so a recording it should not be trusted on says so without --json."""
    from test_ordertrack import FS

    tracker, X, _ = _saved_tracker(tmp_path)
    # Three of the car's windows end to end, the last one's samples held flat.
    sig = np.concatenate([X[0], X[1], np.repeat(X[2][:, :1], X.shape[2], 1)], 1).T
    lines = ["time_s,ax_g,ay_g,az_g"] + [
        f"{i / FS:.6f},{a:.6g},{b:.6g},{c:.6g}" for i, (a, b, c) in enumerate(sig.tolist())
    ]
    csv = tmp_path / "s.csv"
    csv.write_text("\n".join(lines) + "\n")
    res = runner.invoke(app, ["predict", str(tmp_path / "model.npz"), str(csv)])
    assert res.exit_code == 0, res.output
    summary = [ln for ln in res.output.splitlines() if ln.startswith("# median")][0]
    counts: dict[str, int] = {}
    for w in _predict_json(tmp_path / "model.npz", csv)["windows"]:
        for f in w["flags"]:
            counts[f] = counts.get(f, 0) + 1
    assert counts, "no window flagged: the test shows nothing"
    for f, n in counts.items():
        assert f"{f} {n}" in summary, (summary, counts)
