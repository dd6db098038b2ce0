"""Hostile input on the stream, the runtime's model and calibration files, and run folders.

The rules of ``tests/test_hostile.py`` hold here: a child process of the real CLI ends in
exit 0 with strict output (JSON without NaN or Infinity), or in exit 2 with one stderr line
of at most 300 characters; never a traceback; its peak RSS under a stated bound; nothing
written outside its place. In-process cases check the same contracts where a child would
cost more than it proves. A hypothesis fuzz feeds the stream garbage rows, NUL bytes, huge
numbers, empty fields and over-long lines: it never raises, every line it writes is strict
JSON, and every unreadable row is counted and flags the windows holding it.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from brakedist.cli import app
from brakedist.data import guards
from brakedist.deploy.runtime import (
    SIDECAR_FORMAT,
    InputContract,
    OnnxPredictor,
    WindowOnly,
    load_predictor,
)
from brakedist.deploy.stream import RATE_ROWS, Streamer, estimate_rate, parse_rows, run_stream
from brakedist.errors import BrakedistWarning, InputError, plain
from brakedist.io import MAX_STREAM_LINE_BYTES, OVERLONG, follow_lines, read_lines
from brakedist.stats.conformal import Calibration, fit_calibration
from test_hostile import CLI, MAX_LINE, Outcome, assert_refused, snapshot

FS = 25_000.0
L = 1024  # the crafted models' window (one Welch segment): lines soon after the rate
#: Peak RSS bounds of one child, MiB: a stream under ONNX Runtime needs ~90 MiB, a predict
#: (the session reader, pyarrow) ~260 MiB; a torch command ~350 MiB for a refusal.
RSS_ORT_MB = 200
RSS_PREDICT_MB = 400
RSS_TORCH_MB = 800


def slow(*values):
    """A parametrize case that runs in the slow pass only (a child process each)."""
    return pytest.param(*values, marks=pytest.mark.slow)


# ---- helpers -----------------------------------------------------------------------------


def run_cli(*args, stdin: Path | str | None = None, env: dict | None = None, timeout=120):
    """``brakedist ARGS`` in a child, stdin from a file (default: empty); its own peak RSS."""
    with (
        tempfile.TemporaryFile() as out,
        tempfile.TemporaryFile() as err,
        tempfile.TemporaryDirectory() as scratch,
        open(stdin if stdin is not None else os.devnull, "rb") as fin,
    ):
        rss_file = Path(scratch) / "rss"
        p = subprocess.Popen(
            [sys.executable, "-c", CLI, *map(str, args)],
            stdin=fin,
            stdout=out,
            stderr=err,
            env={**os.environ, **(env or {}), "BRAKEDIST_TEST_RSS": str(rss_file)},
        )
        try:
            code = p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            code = p.wait()
        out.seek(0)
        err.seek(0)
        peak = int(rss_file.read_text()) / 1024 if rss_file.exists() else float("inf")
        return Outcome(
            code, out.read().decode(errors="replace"), err.read().decode(errors="replace"), peak
        )


def _no_constant(name):
    raise AssertionError(f"non-standard JSON constant {name}")


def strict_lines(text: str) -> list[dict]:
    """Every line strict JSON (a NaN or Infinity fails)."""
    return [json.loads(ln, parse_constant=_no_constant) for ln in text.splitlines()]


def assert_ok(o: Outcome, rss_mb: float = RSS_ORT_MB, warnings_ok: int = 0) -> None:
    """Exit 0, no traceback, at most ``warnings_ok`` one-line warnings, bounded RSS."""
    assert o.code == 0, (o.code, o.stderr[-2000:])
    assert "Traceback" not in o.stderr + o.stdout
    lines = [ln for ln in o.stderr.splitlines() if ln.strip()]
    assert len(lines) <= warnings_ok, o.stderr[-2000:]
    assert all(ln.startswith("warning: ") and len(ln) <= MAX_LINE for ln in lines), lines
    assert o.peak_mb < rss_mb, f"peak RSS {o.peak_mb:.0f} MiB >= {rss_mb} MiB"


def csv_rows(n: int, fs: float = FS, t0: float = 0.0, seed: int = 0, decimals: int = 9):
    """``n`` data rows (no header) of small noise: a list of lines."""
    rng = np.random.default_rng(seed)
    x = 0.01 * rng.standard_normal((n, 3))
    t = t0 + np.arange(n) / fs
    return [
        f"{ti:.{decimals}f},{a:.6g},{b:.6g},{c:.6g}\n".encode()
        for ti, (a, b, c) in zip(t, x, strict=True)
    ]


HEADER = b"time_s,ax_g,ay_g,az_g\n"


class Mean(WindowOnly):
    """A stand-in Predictor: 20 ft plus 100 x the window's mean (order matters little)."""

    def __init__(self, calibration=None, length=L):
        self.contract = InputContract(FS, length, "stand-in")
        self.calibration = calibration

    def predict(self, x):
        return 20.0 + 100.0 * np.asarray(x, np.float64).mean(axis=(1, 2))


def stream(lines, pred=None, **kw) -> tuple[list[dict], dict, str]:
    """Run lines through a streamer: its records (strict JSON), summary and raw text."""
    out = io.StringIO()
    with warnings.catch_warnings():
        # The end-of-stream count of unreadable rows: the summary carries it too.
        warnings.simplefilter("ignore", BrakedistWarning)
        summary = run_stream(Streamer(pred or Mean(), **kw), lines, out)
    return strict_lines(out.getvalue()), summary, out.getvalue()


# ---- crafted ONNX models ----------------------------------------------------------------


def _graph_input(kind: str, length: int, onnx) -> tuple[int, list, list, str]:
    """The input's type and shape, and the nodes that bring it to a float (batch, 3, L)
    tensor: ``(elem, shape, nodes, name of the tensor the mean reads)``."""
    f32 = onnx.TensorProto.FLOAT
    x_elem, x_shape, nodes, src = f32, ["batch", 3, length], [], "x"
    if kind == "int64-input":
        x_elem = onnx.TensorProto.INT64
        nodes.append(onnx.helper.make_node("Cast", ["x"], ["xf"], to=f32))
        src = "xf"
    if kind == "fixed-length":
        x_shape = ["batch", 3, 1000]
    if kind == "fixed-batch":
        x_shape = [8, 3, length]
    if kind == "batch-of-one":  # declared dynamic, but a reshape of its own needs batch 1
        nodes.append(onnx.helper.make_node("Reshape", [src, "one_row"], ["xr"]))
        src = "xr"
    return x_elem, x_shape, nodes, src


def _graph_mean(kind: str, src: str, onnx) -> list:
    """The nodes from the input to ``mk``: 100 x the window's mean (or a hostile variant)."""
    helper = onnx.helper
    axes = [2] if kind in ("wide-output", "lying-output") else [1, 2]
    if kind == "batch-of-one":
        axes = [1]
    nodes = [helper.make_node("ReduceMean", [src], ["m"], axes=axes, keepdims=0)]
    if kind == "lying-output":  # declared (batch,), but three values a window at run time
        nodes[-1].output[0] = "m3"
        nodes.append(helper.make_node("Reshape", ["m3", "flat"], ["m"]))
    if kind == "sqrt":  # NaN where the window's mean is negative
        nodes.append(helper.make_node("Sqrt", ["m"], ["ms"]))
        nodes.append(helper.make_node("Mul", ["ms", "k"], ["mk"]))
    else:
        nodes.append(helper.make_node("Mul", ["m", "k"], ["mk"]))
    return nodes


def _graph_output(kind: str, onnx) -> tuple[int, list, list, list, list]:
    """The nodes from ``mk`` to ``distance_ft``, and the graph's outputs:
    ``(elem, shape, nodes, extra inputs, extra outputs)``."""
    f32, helper = onnx.TensorProto.FLOAT, onnx.helper
    y_elem, y_shape = f32, ["batch"]
    inputs, extra_out = [], []
    if kind == "wide-output":
        y_shape = ["batch", 3]
    if kind == "int-output":
        nodes = [
            helper.make_node("Add", ["mk", "b"], ["yf"]),
            helper.make_node("Cast", ["yf"], ["distance_ft"], to=onnx.TensorProto.INT64),
        ]
        y_elem = onnx.TensorProto.INT64
    elif kind == "two-inputs":
        nodes = [
            helper.make_node("Add", ["mk", "speed"], ["mks"]),
            helper.make_node("Add", ["mks", "b"], ["distance_ft"]),
        ]
        inputs.append(helper.make_tensor_value_info("speed", f32, ["batch"]))
    else:
        nodes = [helper.make_node("Add", ["mk", "b"], ["distance_ft"])]
    if kind == "two-outputs":
        extra_out.append(helper.make_tensor_value_info("m", f32, ["batch"]))
    return y_elem, y_shape, nodes, inputs, extra_out


def _graph(kind: str, length: int = L):
    """A small graph (20 + 100 * mean of the window) or one of its hostile variants.

    Tests that serve one are skipped where the export extra (onnx, onnxruntime) is not
    installed.
    """
    pytest.importorskip("onnxruntime")
    onnx = pytest.importorskip("onnx")
    helper, numpy_helper = onnx.helper, onnx.numpy_helper
    x_elem, x_shape, nodes, src = _graph_input(kind, length, onnx)
    nodes += _graph_mean(kind, src, onnx)
    y_elem, y_shape, tail, inputs, extra_out = _graph_output(kind, onnx)
    nodes += tail
    k, b = 100.0, {"nan": float("nan"), "inf": float("inf")}.get(kind, 20.0)
    inits = [
        numpy_helper.from_array(np.array(k, np.float32), "k"),
        numpy_helper.from_array(np.array(b, np.float32), "b"),
        numpy_helper.from_array(np.array([1, 3 * length], np.int64), "one_row"),
        numpy_helper.from_array(np.array([-1], np.int64), "flat"),
    ]
    g = helper.make_graph(
        nodes,
        "crafted",
        [helper.make_tensor_value_info("x", x_elem, x_shape), *inputs],
        [helper.make_tensor_value_info("distance_ft", y_elem, y_shape), *extra_out],
        inits,
    )
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    return m.SerializeToString()


def sidecar(calibration=None, length: int = L) -> dict:
    return {
        "format": SIDECAR_FORMAT,
        "contract": {
            "sample_rate": FS,
            "window_length": length,
            "axes": ["ax_g", "ay_g", "az_g"],
            "units": "g",
            "label_unit": "ft",
            "model": "crafted",
            "data_sha256": None,
            "version": "0",
        },
        "calibration": calibration,
    }


def crafted(folder: Path, kind: str = "ok", calibration=None, side: dict | None = None) -> Path:
    """``folder/KIND.onnx`` and its sidecar (JSON written as given: NaN allowed)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{kind}.onnx"
    path.write_bytes(_graph(kind))
    text = json.dumps(side if side is not None else sidecar(calibration))
    path.with_suffix(".json").write_text(text)
    return path


def calibration(length: int = L, **change) -> dict:
    """A valid calibration of the crafted models (intervals for two surfaces, 25 sessions
    each, and a spectral reference at 25 kHz), with fields replaced."""
    rng = np.random.default_rng(0)
    ses = np.repeat(np.arange(50), 4)
    surf = np.where(ses < 25, "asphalt", "concrete")
    err = np.abs(rng.standard_normal(ses.size))
    bands = guards.band_edges(FS).size - 1
    ood = {
        "sample_rate": FS,
        "window_length": L,
        "reference_db": rng.normal(-80, 3, (3, bands)).round(2).tolist(),
        "threshold_db": 1e6,  # nothing here is out of distribution
        "calibration_max_db": 1.0,
        "margin": 1.25,
    }
    d = fit_calibration(err, ses, surf, (0.0, 1000.0), ood=ood).to_dict()
    d.update(change)
    return d


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> Path:
    """The crafted ONNX models, written once."""
    root = tmp_path_factory.mktemp("models")
    for kind in ("ok", "nan", "inf", "sqrt"):
        crafted(root, kind)
    return root


@pytest.fixture
def env(tmp_path: Path) -> dict:
    return {"BRAKEDIST_CACHE": str(tmp_path / "cache"), "MPLCONFIGDIR": str(tmp_path / "mpl")}


def _session_csv(path: Path, n: int = 3000, seed: int = 0) -> Path:
    path.write_bytes(HEADER + b"".join(csv_rows(n, seed=seed)))
    return path


# ---- 1. a garbled row never ends the stream ----------------------------------------------

GARBLED = [
    b"0.1,2.0,3.0,abc\n",
    b"0.1,,0.0,0.0\n",
    b"N/A,N/A,N/A,N/A\n",
    b"0.1,0.0\x00,0.0,0.0\n",
    b"\x00\x00\x00\x00\n",
    b"0.1;0.0;0.0;0.0\n",
    b"0.1,1,2,3,4\n",
    b"0.1,1\n",
    b",,,\n",
    b"nan,0,0,0\n",  # a time that is not a number
    b"1e5000,0,0,0\n",  # an infinite time
    b"1e300,0,0,0\n",  # a time past any clock
    b"0x10,0,0,0\n",
    b"\xff\xfe\xfd,0,0,0\n",
    b"0.1,1.0.0,0,0\n",
    OVERLONG,
]


@pytest.mark.parametrize("bad", GARBLED, ids=[repr(b[:14]) for b in GARBLED])
def test_a_garbled_row_is_counted_flagged_and_the_stream_goes_on(bad):
    rows = csv_rows(4000)
    at = 2100  # data row 2101, after the rate is read
    rows[at] = bad
    recs, summary, _ = stream([HEADER, *rows])
    assert summary["malformed_rows"] == 1 and summary["rows"] == 4000
    holding = [r for r in recs if r["row"] - L < at + 1 <= r["row"]]
    assert holding and all("malformed" in r["flags"] for r in holding)
    assert all(r["malformed_rows"] == [at + 1] and r["interval_ft"] is None for r in holding)
    # One held sample in 256 still gives an estimate; the lines after it are clean.
    assert all(r["estimate_ft"] is not None for r in holding)
    assert recs[-1]["row"] == 4000 - (4000 - L) % (L // 2) and recs[-1]["flags"] == []


def test_garbled_rows_through_the_cli(models, tmp_path, env):
    rows = csv_rows(5000)
    for i, bad in zip(range(2500, 5000, 150), GARBLED, strict=False):
        rows[i] = bad
    path = tmp_path / "in.csv"
    path.write_bytes(HEADER + b"".join(rows))
    o = run_cli("stream", models / "ok.onnx", stdin=path, env=env)
    assert_ok(o, warnings_ok=1)
    assert "rows could not be read" in o.stderr and f"{len(GARBLED)} of 5000" in o.stderr
    recs = strict_lines(o.stdout)
    assert recs and any("malformed" in r["flags"] for r in recs)
    assert any(r["flags"] == [] for r in recs)


def test_parse_rows_never_raises_on_junk():
    lines = [b"0.1,1,2,3\n", b"1,2,3,abc\n", b"\x00,\x00,\x00,\x00\n", b"0.2,4,5,6\n"]
    rows, bad = parse_rows(lines, 10)
    assert bad == [11, 12]
    assert rows[0].tolist() == [0.1, 1, 2, 3] and rows[3].tolist() == [0.2, 4, 5, 6]
    assert np.isnan(rows[1:3]).all()
    # NumPy >= 2.3 raises where older ones warned on text after the numbers
    rows, bad = parse_rows([b"0.1,1,2,3abc\n", b"0.2,1,2,3\n"], 1)
    assert bad == [1] and rows[1].tolist() == [0.2, 1, 2, 3]


# ---- 4. ONNX models that load but would fail when run -------------------------------------

ONNX_CASES = {
    "int64-input": "input of tensor(int64)",
    "two-inputs": "2 inputs",
    "two-outputs": "2 outputs",
    "fixed-length": "[batch, 3, 1024]",
    "fixed-batch": "fixed batch of 8",
    "wide-output": "output of shape",
    "int-output": "output of tensor(int64)",
    "batch-of-one": "the model failed on 4 window(s)",
    "lying-output": "gave float32 of shape [3] for 1 window(s)",
}


@pytest.mark.parametrize("kind", list(ONNX_CASES))
def test_onnx_off_contract_is_refused_at_load(tmp_path, kind):
    path = crafted(tmp_path, kind)
    with pytest.raises(InputError) as e:
        load_predictor(path, threads=1)
    line = str(e.value)
    assert ONNX_CASES[kind] in line and len(line) <= MAX_LINE - 7, line
    assert "\n" not in line


@pytest.mark.parametrize(
    ("kind", "verb"),
    [
        ("two-inputs", "stream"),
        ("batch-of-one", "predict"),
        ("lying-output", "stream"),
        slow("two-inputs", "predict"),
        slow("batch-of-one", "stream"),
        slow("lying-output", "predict"),
        slow("fixed-length", "stream"),
        slow("int64-input", "predict"),
    ],
)
def test_onnx_off_contract_is_one_line_from_the_cli(tmp_path, env, verb, kind):
    path = crafted(tmp_path / "m", kind)
    csv = _session_csv(tmp_path / "s.csv")
    before = snapshot(tmp_path, (tmp_path / "cache", tmp_path / "mpl"))
    args = ("predict", path, csv) if verb == "predict" else ("stream", path)
    o = run_cli(*args, stdin=csv, env=env)
    assert_refused(o, f"{kind}.onnx", rss_mb=RSS_ORT_MB)
    assert snapshot(tmp_path, (tmp_path / "cache", tmp_path / "mpl")) == before


def test_the_well_formed_crafted_model_serves(models):
    p = load_predictor(models / "ok.onnx", threads=1)
    x = np.full((5, 3, L), 0.01, np.float32)
    np.testing.assert_allclose(p.predict(x), 21.0, rtol=1e-6)
    with pytest.raises(InputError, match="windows of 1024"):
        p.predict(np.zeros((1, 3, 100), np.float32))


# ---- 5. NaN and infinite predictions are flagged and null; a NaN fusion block refused -----


def _predicted(models: Path, kind: str, csv: Path, env: dict, child: bool) -> dict:
    if child:
        o = run_cli("predict", models / f"{kind}.onnx", csv, "--json", env=env)
        assert_ok(o, rss_mb=RSS_PREDICT_MB)
        return json.loads(o.stdout, parse_constant=_no_constant)
    res = CliRunner().invoke(app, ["predict", str(models / f"{kind}.onnx"), str(csv), "--json"])
    assert res.exit_code == 0 and res.stderr == "", res.output
    return json.loads(res.stdout, parse_constant=_no_constant)


@pytest.mark.parametrize(("kind", "child"), [("nan", True), ("inf", False), ("sqrt", False)])
def test_nonfinite_predictions_are_null_and_flagged_in_predict(models, tmp_path, env, kind, child):
    csv = _session_csv(tmp_path / "s.csv", n=6000, seed=3)
    res = _predicted(models, kind, csv, env, child)
    ws = res["windows"]
    bad = [w for w in ws if w["prediction_ft"] is None]
    assert bad and all("nonfinite_prediction" in w["flags"] for w in bad)
    assert all("nonfinite_prediction" not in w["flags"] for w in ws if w["prediction_ft"])
    if kind == "sqrt":  # some windows' mean is positive: the median is theirs
        assert len(bad) < len(ws) and res["median_ft"] is not None
    else:
        assert len(bad) == len(ws) and res["median_ft"] is None
    # The table: an empty field, never "nan"
    res = CliRunner().invoke(app, ["predict", str(models / f"{kind}.onnx"), str(csv)])
    assert res.exit_code == 0 and "nonfinite_prediction" in res.stderr, res.output
    assert "nan" not in res.stdout.lower() and "inf" not in res.stdout.lower()


@pytest.mark.parametrize(("kind", "child"), [("nan", True), ("inf", False)])
def test_nonfinite_predictions_are_null_and_flagged_in_stream(models, tmp_path, env, kind, child):
    csv = _session_csv(tmp_path / "s.csv", n=3000)
    if child:
        o = run_cli("stream", models / f"{kind}.onnx", stdin=csv, env=env)
        assert_ok(o)
        recs = strict_lines(o.stdout)
    else:
        p = load_predictor(models / f"{kind}.onnx", threads=1)
        recs, _, _ = stream(csv.read_bytes().splitlines(keepends=True), p)
    assert recs and all(r["estimate_ft"] is None for r in recs)
    assert all("nonfinite_prediction" in r["flags"] and r["interval_ft"] is None for r in recs)


def test_stream_json_is_strict_even_for_a_huge_estimate():
    class Huge(Mean):
        def predict(self, x):
            return np.full(len(x), 1e308)

    cal = calibration(label_range_ft=[-1e308, 1e308])
    recs, _, text = stream([HEADER, *csv_rows(3000)], Huge(cal))
    assert recs and "Infinity" not in text and "NaN" not in text
    assert all(r["estimate_ft"] == 1e308 for r in recs)


FUSION = {
    "nan-coef": {"dist_coef": {"asphalt": [float("nan"), 0.1]}},
    "inf-coef": {"dist_coef": {"asphalt": [1.0, float("inf")]}},
    "nan-weight": {"weight": {"asphalt": float("nan")}},
    "string-coef": {"dist_coef": {"asphalt": ["1", 0.1]}},
    "bool-weight": {"weight": {"asphalt": True}},
    "negative-b": {"dist_coef": {"asphalt": [1.0, -0.1]}},
    "short-coef": {"dist_coef": {"asphalt": [1.0]}},
    "weight-list": {"weight": [0.5]},
    "mae-list": {"train_mae_ft": [["a", 1]]},
    "nan-mae": {"train_mae_ft": {"asphalt": {"0.5": float("nan")}}},
    "empty": {"weight": {}, "dist_coef": {}},
}


@pytest.mark.parametrize("case", list(FUSION))
def test_a_fusion_block_with_a_nonfinite_or_malformed_field_is_refused(case):
    from brakedist.models.ordertrack.fusion import SpeedFusion

    good = {"weight": {"asphalt": 0.5}, "dist_coef": {"asphalt": [1.0, 0.1]}}
    assert SpeedFusion.from_dict(good).dist_coef == {"asphalt": (1.0, 0.1)}
    with pytest.raises(InputError, match="ordertrack\\+speed: malformed state") as e:
        SpeedFusion.from_dict({**good, **FUSION[case]})
    assert len(str(e.value)) <= MAX_LINE - 7
    with pytest.raises(InputError):
        SpeedFusion.from_dict([1, 2])  # not an object at all


@pytest.fixture(scope="module")
def fused_file(tmp_path_factory) -> Path:
    """A small fitted tracker with a fusion block, saved."""
    from brakedist.models.ordertrack.fusion import SpeedFusion
    from test_ordertrack import FS as TFS
    from test_ordertrack import OrderTracker, _car, _sessions

    rng = np.random.default_rng(0)
    train = _sessions(rng, _car(rng), 3, windows=2)
    X = train.X
    tracker = OrderTracker(TFS).fit(X, train.y, train.meta())
    tracker.speed_fusion = SpeedFusion(
        {"asphalt": 0.5, "concrete": 0.5}, {"asphalt": (1.0, 0.1), "concrete": (1.0, 0.1)}
    )
    path = tmp_path_factory.mktemp("fused") / "model.npz"
    tracker.save(path)
    return path


@pytest.mark.parametrize("coef", [float("nan"), float("inf")])
def test_a_model_file_with_a_nan_fusion_coefficient_is_refused_at_load(fused_file, tmp_path, coef):
    from brakedist.models.ordertrack import OrderTracker

    OrderTracker.load(fused_file)  # the file as saved loads
    with np.load(fused_file) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(bytes(arrays["meta"]).decode())
    meta["speed_fusion"]["dist_coef"]["concrete"] = [coef, 0.1]
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    bad = tmp_path / "model.npz"
    np.savez(bad, **arrays)
    with pytest.raises(InputError, match="not a finite number"):
        OrderTracker.load(bad)
    res = CliRunner().invoke(app, ["stream", str(bad)], input=b"")
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output
    assert "not a finite number" in res.stderr


# ---- 6. numbers that overflow: timestamps past any clock ----------------------------------


def test_extreme_timestamps_never_make_the_clock_infinite(models, tmp_path, env):
    rows = csv_rows(6000)
    rows[2600] = b"1e308,0,0,0\n"
    rows[3100] = b"-1.7e308,0,0,0\n"
    rows[3600] = b"1e309,0,0,0\n"  # inf once parsed
    rows[4100] = b"-1e309,0,0,0\n"
    rows[4600] = b"9e15,0,0,0\n"  # past MAX_TIME_S
    rows[5100] = b"%.9f,1e308,-1e308,3e38\n" % (5100 / FS)  # past float32: nonfinite
    path = tmp_path / "in.csv"
    path.write_bytes(HEADER + b"".join(rows))
    o = run_cli("stream", models / "ok.onnx", stdin=path, env=env)
    assert_ok(o, warnings_ok=1)
    recs = strict_lines(o.stdout)
    assert all(abs(r["time_s"]) < 1.0 for r in recs)
    assert "5 of 6000 rows could not be read" in o.stderr
    assert any("nonfinite" in r["flags"] for r in recs)  # the huge samples' windows


@pytest.mark.parametrize("t0", [1.7e9, -1e9, 9.9e9])
def test_a_large_but_representable_clock_streams(t0):
    recs, summary, _ = stream([HEADER, *csv_rows(3000, t0=t0, decimals=6)])
    assert summary["malformed_rows"] == 0 and recs
    assert all(r["flags"] == [] for r in recs)
    assert recs[0]["time_s"] == pytest.approx(t0 + (L - 1) / FS, abs=1e-5)


def test_a_clock_past_any_range_is_refused_in_one_line():
    rows = [f"{1e12 + i / FS:.6f},0,0,0\n".encode() for i in range(8 * RATE_ROWS)]
    with pytest.raises(InputError, match="no steady clock in the first 16384 rows") as e:
        stream([HEADER, *rows])
    assert "16384 of them unreadable" in str(e.value)


# ---- 7. the sample rate is read robustly -------------------------------------------------


def _flags(recs) -> set:
    return {f for r in recs for f in r["flags"]}


@pytest.mark.parametrize("where", [0, 1, 7, 1000, 2047])
def test_one_garbled_row_early_does_not_decide_the_rate(where):
    rows = csv_rows(4000)
    rows[where] = b"garbage\n"
    recs, summary, _ = stream([HEADER, *rows])
    assert summary["malformed_rows"] == 1
    assert "resampled" not in _flags(recs)
    assert sum(bool(r["flags"]) for r in recs) <= 2  # the windows holding it only


def test_two_percent_garbled_rows_neither_resample_nor_silence_the_stream():
    rows = csv_rows(8000)
    rng = np.random.default_rng(1)
    hit = rng.choice(len(rows), size=len(rows) // 50, replace=False)
    for i in hit:
        rows[i] = b"1.0,2.0,3.0,abc\n"
    recs, summary, _ = stream([HEADER, *rows])
    clean, _, _ = stream([HEADER, *csv_rows(8000)])
    assert summary["malformed_rows"] == len(hit)
    assert "resampled" not in _flags(recs)
    # Flagged malformed (no interval), but each still with an estimate close to the clean one.
    assert len(recs) == len(clean)
    est = np.array([r["estimate_ft"] for r in recs], float)
    want = np.array([r["estimate_ft"] for r in clean], float)
    assert np.isfinite(est).all()
    np.testing.assert_allclose(est, want, atol=0.05)


def test_many_garbled_rows_give_no_estimate_but_go_on():
    rows = csv_rows(6000)
    for i in range(2500, 6000, 10):  # 10 % of the rows: more than a window may hold
        rows[i] = b"1.0,2.0,3.0,abc\n"
    recs, summary, _ = stream([HEADER, *rows])
    late = [r for r in recs if r["row"] > 2500 + L]
    assert late and all(r["estimate_ft"] is None and "malformed" in r["flags"] for r in late)
    assert all("nonfinite_prediction" not in r["flags"] for r in late)


def test_the_rate_survives_wrong_times_and_a_gap_in_the_first_rows():
    t = np.arange(RATE_ROWS, dtype=np.float64) / FS
    t[[5, 300, 301, 900]] = [55.0, -3.0, 1e-9, 0.5]  # wrong times that parse
    t[1200:] += 0.01  # a gap of 250 periods
    t[[10, 11, 12, 1500]] = np.nan  # unreadable rows keep their place
    assert estimate_rate(t) == pytest.approx(FS, rel=2e-5)


def test_a_rounded_clock_at_another_rate_is_still_resampled_exactly():
    fs = 25_600.0
    rows = csv_rows(int(0.4 * fs), fs=fs, decimals=6)
    for i in (0, 3, 900, 1500):
        rows[i] = b"N/A\n"
    recs, summary, _ = stream([HEADER, *rows])
    assert recs and summary["malformed_rows"] == 4
    assert all("resampled" in r["flags"] for r in recs)
    t = np.array([float(r.split(b",")[0]) if r != b"N/A\n" else np.nan for r in rows])
    assert estimate_rate(t[:RATE_ROWS]) == pytest.approx(fs, rel=2e-5)


def test_a_stream_that_starts_with_garbage_reads_on_until_its_clock():
    rows = [b"\x00garbage\n"] * 3000 + csv_rows(6000, t0=0.12)
    recs, summary, _ = stream([HEADER, *rows])
    assert summary["malformed_rows"] == 3000 and recs
    assert "resampled" not in _flags(recs)
    assert any(r["flags"] == [] and r["estimate_ft"] is not None for r in recs)


# ---- 8. a line is capped -----------------------------------------------------------------


def test_read_lines_caps_a_line_without_holding_it():
    big = b"1" * (5 * MAX_STREAM_LINE_BYTES)
    fh = io.BytesIO(HEADER + big + b"\n" + b"0,0,0,0\n" + b"x" * (MAX_STREAM_LINE_BYTES + 1))
    got = list(read_lines(fh))
    assert got == [HEADER, OVERLONG, b"0,0,0,0\n", OVERLONG]
    exact = b"2" * MAX_STREAM_LINE_BYTES + b"\n"  # at the limit: kept
    assert list(read_lines(io.BytesIO(exact))) == [exact]


def test_a_200mb_line_in_a_stream_costs_no_memory(models, tmp_path, env):
    path = tmp_path / "in.csv"
    rows = csv_rows(4000)
    with open(path, "wb") as fh:
        fh.write(HEADER + b"".join(rows[:3000]))
        fh.write(b"0.12," + b"9" * (1 << 20))
        for _ in range(199):
            fh.write(b"9" * (1 << 20))
        fh.write(b",0,0\n" + b"".join(rows[3001:]))
    o = run_cli("stream", models / "ok.onnx", stdin=path, env=env)
    assert_ok(o, warnings_ok=1)
    assert "1 of 4000 rows could not be read (first: row 3001)" in o.stderr
    recs = strict_lines(o.stdout)
    assert any("malformed" in r["flags"] for r in recs)


def test_a_stream_of_dev_zero_is_refused_in_bounded_memory(models, env):
    o = run_cli("stream", models / "ok.onnx", stdin="/dev/zero", env=env, timeout=60)
    assert_refused(o, "<stdin>, row 0", "must be the header", rss_mb=RSS_ORT_MB)


def test_follow_caps_a_line_too(tmp_path):
    path = tmp_path / "live.csv"
    path.write_bytes(HEADER + b"7" * (3 * MAX_STREAM_LINE_BYTES) + b"\n0,0,0,0\n" + b"8" * 100)
    got = list(follow_lines(path, poll_s=0.01, idle_timeout_s=0.1))
    assert got == [HEADER, OVERLONG, b"0,0,0,0\n", b"8" * 100]


# ---- 9. the run lock covers every writer and every reader that writes elsewhere ---------


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    """A one-epoch linear run on the tiny data set (trained in this process)."""
    from conftest import write_tiny_dataset

    root = tmp_path_factory.mktemp("hostile-stream-run")
    ds = write_tiny_dataset(root / "tiny")
    run = root / "run"
    res = CliRunner().invoke(
        app,
        ["train", str(ds), "--model", "linear", "--preset", "quick", "--epochs", "1",
         "--length", "2000", "--quiet", "--out", str(run)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    return ds, run


def test_readers_and_writers_of_a_run_exclude_each_other(tmp_path):
    from brakedist.ownership import own_folder, reading_folder

    run = tmp_path / "run"
    run.mkdir()
    with reading_folder(run), reading_folder(run):  # readers share
        with pytest.raises(InputError, match="another brakedist process is using"):
            with own_folder(run):
                pass
    with own_folder(run):
        with pytest.raises(InputError, match="another brakedist process is writing this run"):
            with reading_folder(run):
                pass
    with reading_folder(run):  # and all of it freed again
        pass
    ro = tmp_path / "nolock"  # a folder with no lock file and none to create: read
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with reading_folder(ro):
            pass
    finally:
        ro.chmod(0o755)


def _lock_cases(ds: Path, run: Path, tmp: Path, other: Path) -> dict[str, tuple]:
    return {
        "export": ("export", run, "--quiet"),
        "export-out": ("export", run, "--out", tmp / "elsewhere" / "m.onnx", "--quiet"),
        "evaluate-data": ("evaluate", run, "--data", other, "--quiet"),
        "evaluate-out": ("evaluate", run, "--out", tmp / "ev", "--quiet"),
        "calibrate": ("calibrate", run, "--data", ds, "--quiet"),
    }


@pytest.mark.parametrize(
    "which",
    [("export", "evaluate-data"), slow(("export-out", "evaluate-out", "calibrate"))],
    ids=["export-evaluate", "more"],
)
def test_no_command_writes_from_a_run_that_train_holds(trained, tmp_path, env, which):
    from filelock import FileLock

    from brakedist.ownership import LOCK_NAME

    ds, run = trained
    other = tmp_path / "other"
    shutil.copytree(ds, other)
    cases = {k: v for k, v in _lock_cases(ds, run, tmp_path, other).items() if k in which}
    skip = (tmp_path / "cache", tmp_path / "mpl")
    lock = (run / LOCK_NAME,)  # opened by every child that tries it
    before = snapshot(run, lock)
    before_tmp = snapshot(tmp_path, skip)
    with FileLock(run / LOCK_NAME):  # what `train` holds while it runs
        with ThreadPoolExecutor(2) as pool:
            outs = pool.map(lambda a: run_cli(*a, env=env), cases.values())
            outs = dict(zip(cases, outs, strict=True))
    for name, o in outs.items():
        line = assert_refused(o, "another brakedist process", rss_mb=RSS_TORCH_MB)
        assert str(run) in line, (name, line)
    assert snapshot(run, lock) == before  # no model.onnx, no external/, no calibration.json
    assert snapshot(tmp_path, skip) == before_tmp


# ---- 12. a damaged calibration ------------------------------------------------------------

_deep = "[" * 100_000 + "]" * 100_000

CALIBRATIONS = {
    "negative-half-width": (
        {"half_width_ft": {"asphalt": {"80": -2.0, "90": 1.0, "95": 2.0}}},
        "negative",
    ),
    "nan-half-width": ({"half_width_ft": {"asphalt": {"80": float("nan")}}}, "not a finite"),
    "string-half-width": ({"half_width_ft": {"asphalt": {"80": "wide"}}}, "not a finite"),
    "half-widths-a-list": ({"half_width_ft": [1, 2, 3]}, "must be objects"),
    "surface-a-number": ({"half_width_ft": {"asphalt": 3.0}}, "must be an object"),
    "no-surfaces": ({"half_width_ft": {}}, "must be objects"),
    "label-range-swapped": ({"label_range_ft": [50.0, 10.0]}, "swapped"),
    "label-range-short": ({"label_range_ft": [1.0]}, "[min, max]"),
    "label-range-inf": ({"label_range_ft": [0.0, float("inf")]}, "not a finite"),
    "full-scale-zero": ({"full_scale_g": 0}, "not positive"),
    "full-scale-nan": ({"full_scale_g": float("nan")}, "not a finite"),
    "full-scale-text": ({"full_scale_g": "500"}, "not a finite"),
    "n-sessions-negative": ({"n_sessions": {"asphalt": -3}}, "not a count"),
    "ood-ragged": ({"ood": {**calibration()["ood"], "reference_db": [[1.0, 2.0]]}}, "bands"),
    "ood-threshold-nan": ({"ood": {**calibration()["ood"], "threshold_db": float("nan")}}, ""),
    "ood-other-rate": ({"ood": {**calibration()["ood"], "sample_rate": 50_000.0}}, "bands"),
    "ood-a-list": ({"ood": [1, 2]}, "ood must be an object"),
    "format-missing": ({"format": None}, "not a brakedist-calibration-1"),
    "meta-a-string": ({"meta": "x"}, "meta must be an object"),
}


@pytest.mark.parametrize("case", list(CALIBRATIONS))
def test_a_damaged_calibration_is_one_line_at_load(tmp_path, case):
    change, needle = CALIBRATIONS[case]
    path = crafted(tmp_path, "ok", calibration(**change))
    with pytest.raises(InputError) as e:
        OnnxPredictor(path, threads=1)
    line = str(e.value)
    assert needle in line and "ok.json" in line and len(line) <= MAX_LINE - 7, line


def test_the_valid_calibration_serves_intervals(tmp_path):
    p = OnnxPredictor(crafted(tmp_path, "ok", calibration()), threads=1)
    recs, _, _ = stream([HEADER, *csv_rows(3000)], p, surface="asphalt")
    lo, hi = recs[0]["interval_ft"]["90"]
    assert lo < recs[0]["estimate_ft"] < hi


@pytest.mark.parametrize(
    "damage",
    [
        _deep,
        json.dumps(calibration(full_scale_g=-1)),
        slow(b"{not json"),
        slow("[1, 2]"),
        slow(b"\xff\xfe{}"),
    ],
    ids=["deep", "negative-full-scale", "junk", "list", "not-utf8"],
)
def test_a_damaged_sidecar_calibration_from_the_cli(tmp_path, env, damage):
    path = crafted(tmp_path / "m", "ok")
    if isinstance(damage, bytes):  # the whole sidecar
        side = damage
    else:
        side = json.dumps(sidecar()).replace('"calibration": null', f'"calibration": {damage}')
        side = side.encode()
    path.with_suffix(".json").write_bytes(side)
    csv = _session_csv(tmp_path / "s.csv")
    o = run_cli("predict", path, csv, env=env)
    assert_refused(o, "ok.json", rss_mb=RSS_ORT_MB)


@pytest.mark.parametrize("damage", ["negative", slow("deep")])
def test_a_damaged_calibration_json_in_a_run_folder(trained, tmp_path, env, damage):
    ds, run = trained
    mine = tmp_path / "run"
    shutil.copytree(run, mine)
    text = _deep if damage == "deep" else json.dumps(calibration(half_width_ft={"a": {"90": -1}}))
    (mine / "calibration.json").write_text(text)
    csv = ds / "brake_data_csv" / "session_00.csv"
    before = snapshot(mine, ())
    for args in (("predict", mine, csv), ("evaluate", mine, "--quiet")):
        o = run_cli(*args, env=env)
        assert_refused(o, "calibration.json", rss_mb=RSS_TORCH_MB)
    assert snapshot(mine, ()) == before  # evaluate wrote nothing before refusing


def test_a_negative_half_width_never_inverts_an_interval():
    with pytest.raises(InputError, match="negative"):
        Calibration.from_dict(calibration(half_width_ft={"asphalt": {"90": -0.5}}))


# ---- 15. --idle-timeout, --follow of a truncated or replaced file, numpy reprs -----------


@pytest.mark.parametrize("value", ["nan", "-1", slow("inf"), slow("-inf")])
def test_idle_timeout_must_end(models, tmp_path, env, value):
    live = _session_csv(tmp_path / "live.csv", n=10)
    o = run_cli(
        "stream", models / "ok.onnx", "--follow", live, "--idle-timeout", value, env=env,
        timeout=30,
    )  # fmt: skip
    assert_refused(o, "--idle-timeout must be a finite number", rss_mb=RSS_ORT_MB)
    with pytest.raises(InputError, match="finite"):
        next(follow_lines(live, idle_timeout_s=float(value)))


def test_idle_timeout_without_follow_is_refused(models, env):
    o = run_cli("stream", models / "ok.onnx", "--idle-timeout", "1", env=env)
    assert_refused(o, "--idle-timeout needs --follow", rss_mb=RSS_ORT_MB)


def _follow_in_thread(path: Path, got: list, **kw) -> threading.Thread:
    def reader():
        got.extend(follow_lines(path, poll_s=0.01, **kw))

    th = threading.Thread(target=reader)
    th.start()
    return th


def _wait_for(cond, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline
        time.sleep(0.01)


def test_follow_reads_a_truncated_file_again_from_its_start(tmp_path):
    path = tmp_path / "live.csv"
    first = [HEADER, *csv_rows(50)]
    path.write_bytes(b"".join(first))
    got: list[bytes] = []
    th = _follow_in_thread(path, got, idle_timeout_s=1.0)
    _wait_for(lambda: len(got) >= len(first))
    second = [HEADER, *csv_rows(20, seed=5)]
    with open(path, "r+b") as fh:  # copytruncate: the same file, emptied, written again
        fh.truncate(0)
    path.write_bytes(b"".join(second))  # shorter than what was read
    th.join()
    assert got == first + second


def test_follow_opens_a_replaced_file(tmp_path):
    path = tmp_path / "live.csv"
    first = [HEADER, *csv_rows(30)]
    path.write_bytes(b"".join(first) + b"0.5,1,2")  # its last line unfinished
    got: list[bytes] = []
    th = _follow_in_thread(path, got, idle_timeout_s=1.0)
    _wait_for(lambda: len(got) >= len(first))
    second = [HEADER, *csv_rows(2000, seed=6)]  # longer than the first: size says nothing
    tmp = tmp_path / "new.csv"
    tmp.write_bytes(b"".join(second))
    os.replace(tmp, path)
    th.join()
    assert got == [*first, b"0.5,1,2", *second]


def test_a_followed_file_replaced_mid_stream_gives_a_clock_step(tmp_path):
    path = tmp_path / "live.csv"
    path.write_bytes(HEADER + b"".join(csv_rows(3000)))
    out = io.StringIO()
    s = Streamer(Mean(), name=str(path))

    def replace_later():
        time.sleep(0.3)
        tmp = tmp_path / "next.csv"
        tmp.write_bytes(HEADER + b"".join(csv_rows(3000, seed=2)))  # its clock from 0 again
        os.replace(tmp, path)

    th = threading.Thread(target=replace_later)
    th.start()
    summary = run_stream(s, follow_lines(path, poll_s=0.01, idle_timeout_s=1.0), out)
    th.join()
    recs = strict_lines(out.getvalue())
    assert summary["rows"] == 6000 and summary["malformed_rows"] == 0  # the header skipped
    assert [r["flags"] for r in recs if r["estimate_ft"] is None] == [["clock_step"]]


def test_numpy_reprs_never_reach_a_message():
    msg = (
        f"time_s {np.float64(0.5)!r} after {np.float32(1.5)!r}, row {np.int64(3)!r}, "
        f"{np.True_!r}, {np.str_('a(b)')!r}, {np.float64('nan')!r}"
    )
    assert str(InputError(msg)) == "time_s 0.5 after 1.5, row 3, True, 'a(b)', nan"
    assert plain("a np.float64 type, np.float64(2.5)") == "a np.float64 type, 2.5"


def test_a_clock_error_from_validate_shows_plain_numbers(tiny_dataset):
    f = tiny_dataset / "brake_data_csv" / "session_02.csv"
    lines = f.read_text().splitlines()
    lines[40] = lines[38]  # the clock goes back
    f.write_text("\n".join(lines) + "\n")
    res = CliRunner().invoke(app, ["validate", str(tiny_dataset), "--quiet"])
    assert res.exit_code == 2, res.output
    assert "clock" in res.stderr and "np." not in res.stderr, res.stderr


# ---- the fuzz: garbage rows never stop a stream, and every line is strict JSON ----------

_TOKENS = [b"abc", b"", b"N/A", b"\x00", b"1.0.0", b"--1", b"0x1", b"1e", b"inf5", b"\xff"]
_BASE = [HEADER, *csv_rows(3200, seed=9)]


#: One replacement of a row: ``(data row, kind, value)``; every kind but "huge" makes the
#: row unreadable.
_ROW = st.one_of(
    st.tuples(st.integers(1, 3200), st.just("token"), st.sampled_from(_TOKENS)),
    st.tuples(st.integers(1, 3200), st.just("fields"), st.sampled_from([1, 2, 3, 5, 9])),
    st.tuples(st.integers(1, 3200), st.just("nul"), st.integers(0, 3)),
    st.tuples(
        st.integers(1, 3200), st.just("long"), st.sampled_from([MAX_STREAM_LINE_BYTES, 3 << 16])
    ),
    st.tuples(
        st.integers(1, 3200), st.just("time"), st.sampled_from([b"1e308", b"-1e309", b"nan"])
    ),
    st.tuples(
        st.integers(1, 3200), st.just("huge"), st.sampled_from([b"1e308", b"-3e38", b"499.9"])
    ),
    st.tuples(st.integers(1, 3200), st.just("bin"), st.binary(min_size=1, max_size=40)),
)


def _apply(changes) -> tuple[list[bytes], list[int]]:
    """The base stream with the changes made: its lines and its unreadable data rows."""
    lines = list(_BASE)
    bad = set()
    for i, kind, v in changes:
        cells = _BASE[i].rstrip(b"\n").split(b",")
        t = cells[0]
        if kind == "token":
            cells[i % 4] = v
            new = b",".join(cells)
        elif kind == "fields":
            new = b",".join([t] * v)
        elif kind == "nul":
            cells[v] += b"\x00"
            new = b",".join(cells)
        elif kind == "long":
            new = t + b"," + b"1" * v + b",0,0"
        elif kind == "time":
            new = v + b",0,0,0"
        elif kind == "huge":  # readable: samples past float32 (nonfinite), or at full scale
            lines[i] = t + b"," + v + b"," + v + b",0\n"
            bad.discard(i)
            continue
        else:
            new = v.replace(b"\n", b"").replace(b"\r", b"") + b"\x00"
        lines[i] = new + b"\n"
        bad.add(i)
    return lines, sorted(bad)


_FUZZ = settings(
    max_examples=100,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    database=None,
)


@_FUZZ
@given(st.lists(_ROW, max_size=40))
def test_fuzz_stream_never_raises_and_writes_strict_json(changes):
    lines, bad_rows = _apply(changes)
    recs, summary, text = stream(lines)
    assert "NaN" not in text and "Infinity" not in text
    assert summary["malformed_rows"] == len(bad_rows)
    assert summary["rows"] == len(lines) - 1
    for r in recs:
        if r["estimate_ft"] is None and r["flags"] in (["gap"], ["clock_step"]):
            continue
        holds = [b for b in bad_rows if r["row"] - L < b <= r["row"]]
        assert ("malformed" in r["flags"]) == bool(holds), (r, holds)
        if holds:
            assert r["interval_ft"] is None and r["malformed_rows"] == holds[:10]
    assert recs  # the stream went on to its end


_BYTES_BASE = b"".join([HEADER, *csv_rows(2600, seed=4)])


@st.composite
def _mutated_bytes(draw):
    """The base stream's bytes with a few spans replaced, inserted, deleted or repeated."""
    data = bytearray(_BYTES_BASE)
    for _ in range(draw(st.integers(1, 8))):
        op = draw(st.sampled_from(["replace", "insert", "delete", "repeat"]))
        i = draw(st.integers(0, len(data) - 1))
        if op == "replace":
            data[i] = draw(st.sampled_from(b"0123456789.,-+eEnaif \t\r\n\x00\xff"))
        elif op == "insert":
            data[i:i] = draw(st.binary(max_size=12))
        elif op == "delete":
            del data[i : i + draw(st.integers(1, 40))]
        else:
            j = min(len(data), i + draw(st.integers(1, 60)))
            data[i:i] = bytes(data[i:j]) * draw(st.integers(1, 20))
    return bytes(data)


@_FUZZ
@given(_mutated_bytes())
def test_fuzz_stream_bytes_end_in_strict_json_or_one_line(data):
    out = io.StringIO()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BrakedistWarning)
            summary = run_stream(Streamer(Mean()), read_lines(io.BytesIO(data)), out)
    except InputError as err:  # a damaged header, or no steady clock: one short line
        assert "\n" not in str(err) and len(str(err)) <= MAX_LINE - 7
        return
    strict_lines(out.getvalue())
    assert summary["rows"] >= summary["malformed_rows"] >= 0
