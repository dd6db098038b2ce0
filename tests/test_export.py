"""brakedist export: ONNX parity with torch for every registered model, the file, the sidecar."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")
torch = pytest.importorskip("torch")

from brakedist.cli import app  # noqa: E402
from brakedist.deploy.export import PARITY_FT, onnx_bytes, parity_excess  # noqa: E402
from brakedist.deploy.runtime import load_predictor, ort_session  # noqa: E402
from brakedist.models.registry import model_info, model_kind, model_names  # noqa: E402
from brakedist.train.module import BrakeRegressor  # noqa: E402

pytestmark = pytest.mark.onnx
runner = CliRunner()


@pytest.fixture(scope="module")
def real_windows(tmp_path_factory) -> np.ndarray:
    """Simulated sessions' constant-speed spans (real accelerometer-like signal), in g."""
    from brakedist.api import simulate
    from brakedist.data import load_dataset

    root = simulate(tmp_path_factory.mktemp("sim") / "d", sessions_per_surface=1, seed=3)
    ds = load_dataset(root)
    return np.stack([ds.valid(i)[:10_000].T for i in range(ds.n_sessions)]).astype(np.float32)


def _randomised(name: str, x: np.ndarray) -> BrakeRegressor:
    """A model of ``name`` with every weight and BN statistic random (none left at 0 or 1),
    so its output depends on the input and a wrong op shows as a difference."""
    L = model_info(name).default_length
    torch.manual_seed(0)  # the factory's own init draws from the global generator
    g = torch.Generator().manual_seed(0)
    xs = x[..., :L].astype(np.float64)
    m = BrakeRegressor(name, L, 25_000.0, xs.mean((0, 2)), xs.std((0, 2)), init_bias=40.0)
    with torch.no_grad():
        for p in m.model.parameters():
            p.add_(0.1 * torch.randn(p.shape, generator=g))
        for mod in m.model.modules():
            if isinstance(mod, torch.nn.modules.batchnorm._BatchNorm):
                mod.running_mean.normal_(0, 0.1, generator=g)
                mod.running_var.uniform_(0.5, 2.0, generator=g)
    return m.eval()


@pytest.mark.parametrize("name", [n for n in model_names() if model_kind(n) == "network"])
def test_ort_matches_torch_on_real_windows(name, real_windows):
    L = model_info(name).default_length
    m = _randomised(name, real_windows)
    model = onnx_bytes(m, L)
    proto = onnx.load_from_string(model)
    onnx.checker.check_model(proto, full_check=True)
    # One file: every weight inside it, none in external data.
    assert all(t.data_location != onnx.TensorProto.EXTERNAL for t in proto.graph.initializer)
    # The batch axis is symbolic; channels and length are fixed.
    dims = proto.graph.input[0].type.tensor_type.shape.dim
    assert dims[0].dim_param and [d.dim_value for d in dims[1:]] == [3, L]
    sess = ort_session(model, threads=1)
    x = np.concatenate([real_windows[..., :L], real_windows[..., -L:]])  # 2 windows a session
    with torch.inference_mode():
        ref = m(torch.from_numpy(x)).numpy().astype(np.float64)
    assert ref.std() > 0.01, "the model must not be constant for the check to mean anything"
    got = sess.run(None, {"x": x})[0].astype(np.float64)
    assert got.shape == (len(x),)
    assert parity_excess(got, ref) <= 0, np.abs(got - ref).max()
    one = sess.run(None, {"x": x[:1]})[0]  # batch 1 through the same graph
    assert parity_excess(one[:1], ref[:1]) <= 0


#: BatchNorms left in the graph: specnet's and physnet's input norm (fed by the spectrum).
_BN_LEFT = {
    "linear": 0,
    "resnet1d": 0,
    "resnet1d_gap": 0,
    "resnet2d": 0,
    "specnet": 1,
    "physnet": 1,
}


@pytest.mark.parametrize("name", ["resnet1d", "resnet1d_gap", "resnet2d", "specnet"])
def test_batchnorm_is_folded_on_a_copy(name, real_windows):
    from brakedist.deploy.onnx_graph import convs_as_2d, fold_batchnorm

    L = model_info(name).default_length
    m = _randomised(name, real_windows).train()  # the run's module, in whatever mode
    before = {k: v.clone() for k, v in m.state_dict().items()}
    ops = [n.op_type for n in onnx.load_from_string(onnx_bytes(m, L)).graph.node]
    assert ops.count("BatchNormalization") == _BN_LEFT[name]
    # The module itself is untouched: same mode, same weights and running statistics.
    assert m.training and all(mod.training for mod in m.model.modules())
    after = m.state_dict()
    assert before.keys() == after.keys()
    assert all(torch.equal(before[k], after[k]) for k in before)
    # The folded copy computes the same function (on the normalised input).
    m.eval()
    x = torch.from_numpy(np.ascontiguousarray(real_windows[..., :L]))
    x = (x - m.norm_mean[None, :, None]) / m.norm_std[None, :, None]
    folded, n = fold_batchnorm(convs_as_2d(m.model))
    assert (
        n
        == sum(isinstance(mod, torch.nn.modules.batchnorm._BatchNorm) for mod in m.model.modules())
        - _BN_LEFT[name]
    )
    with torch.inference_mode():
        ref, got = m.model(x), folded(x)
    assert ref.std() > 0.01 and (got - ref).abs().max().item() <= PARITY_FT


def test_a_1d_stack_runs_in_2d_with_one_reshape_each_way(real_windows):
    # resnet1d's conv stack is one 2D block: no Squeeze/Unsqueeze between its layers.
    m = _randomised("resnet1d", real_windows)
    ops = [n.op_type for n in onnx.load_from_string(onnx_bytes(m, 6288)).graph.node]
    assert ops.count("Conv") == 6 and ops.count("Unsqueeze") == 1
    first, last = ops.index("Unsqueeze"), len(ops) - 1 - ops[::-1].index("MaxPool")
    assert ops[first + 1 : last + 1].count("Squeeze") == 0


def _train(ds: Path, out: Path, model: str = "linear") -> None:
    res = runner.invoke(
        app,
        [
            "train",
            str(ds),
            "--model",
            model,
            "--preset",
            "quick",
            "--epochs",
            "1",
            "--quiet",
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A quick linear run on the tiny data set, with a calibration.json."""
    from conftest import write_tiny_dataset

    root = tmp_path_factory.mktemp("exp")
    ds = write_tiny_dataset(root / "tiny")
    _train(ds, root / "run")
    (root / "run" / "calibration.json").write_text(json.dumps(_calibration()))
    return root / "run"


def _calibration() -> dict:
    """A small valid calibration (its content is not this test's): it is checked at load."""
    from brakedist.stats.conformal import fit_calibration

    ses = np.repeat(np.arange(6), 2)
    err = np.linspace(0.5, 2.0, ses.size)
    return fit_calibration(err, ses, ["asphalt"] * ses.size, (10.0, 40.0)).to_dict()


def test_export_writes_model_and_sidecar(run, tmp_path):
    out = tmp_path / "m.onnx"
    res = runner.invoke(app, ["export", str(run), "--out", str(out), "--json", "--quiet"])
    assert res.exit_code == 0, res.output
    side = json.loads(res.stdout)
    assert json.loads(out.with_suffix(".json").read_text()) == {
        k: v for k, v in side.items() if k != "model_file"
    }
    c = side["contract"]
    assert c["sample_rate"] == 25_000.0 and c["window_length"] == 6288
    assert c["axes"] == ["ax_g", "ay_g", "az_g"] and c["units"] == "g"
    assert c["label_unit"] == "ft" and c["model"] == "linear"
    assert len(c["data_sha256"]) == 64 and c["version"]
    assert side["calibration"] == _calibration()
    assert side["parity"]["max_abs_diff_ft"] <= PARITY_FT
    assert side["parity"]["on"] == "test windows"
    onnx.checker.check_model(onnx.load(str(out)), full_check=True)
    # The same training data gives the same hash; the default output is RUN/model.onnx.
    res = runner.invoke(app, ["export", str(run), "--quiet"])
    assert res.exit_code == 0, res.output
    again = json.loads((run / "model.json").read_text())
    assert again["contract"]["data_sha256"] == c["data_sha256"]


def test_an_exported_models_contract_is_the_sidecars_and_frozen(run, tmp_path):
    """The loaded contract writes back as the sidecar's JSON, key for key and type for type;
    no consumer can change it in place."""
    out = tmp_path / "m.onnx"
    res = runner.invoke(app, ["export", str(run), "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    side = json.loads(out.with_suffix(".json").read_text())
    pred = load_predictor(out, threads=1)
    assert json.dumps(pred.contract.to_dict()) == json.dumps(side["contract"])
    with pytest.raises(dataclasses.FrozenInstanceError):
        pred.contract.window_length = 1  # type: ignore[misc]


def test_data_hash_changes_with_the_training_data(tmp_path):
    from brakedist.data import load_dataset
    from brakedist.deploy.export import data_sha256
    from conftest import write_tiny_dataset

    a = load_dataset(write_tiny_dataset(tmp_path / "a", seed=0))
    b = load_dataset(write_tiny_dataset(tmp_path / "b", seed=1))
    assert data_sha256(a, [0, 1]) == data_sha256(a, [0, 1])
    assert data_sha256(a, [0, 1]) != data_sha256(b, [0, 1])
    assert data_sha256(a, [0, 1]) != data_sha256(a, [0, 2])


def test_int8_is_quantised_and_measured(run, tmp_path):
    out = tmp_path / "q.onnx"
    res = runner.invoke(app, ["export", str(run), "--int8", "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    assert "int8 MAE" in res.stderr
    q = json.loads(out.with_suffix(".json").read_text())["quantization"]
    ops = {n.op_type for n in onnx.load(str(out)).graph.node}
    assert "QuantizeLinear" in ops and "DequantizeLinear" in ops
    assert q["calibration_windows"] > 0 and q["test_windows"] > 0
    assert q["mae_change_ft"] == pytest.approx(q["mae_ft_int8"] - q["mae_ft_float"])
    assert q["within_0_1_ft"] == (abs(q["mae_change_ft"]) <= 0.1)
    assert q["speedup"] > 0 and np.isfinite(q["mean_abs_diff_ft"])


def _dequantized_weights(proto) -> dict[str, bool]:
    """Product node name -> whether its weight comes through a DequantizeLinear."""
    made_by = {o: n.op_type for n in proto.graph.node for o in n.output}
    return {
        n.name: made_by.get(n.input[1]) == "DequantizeLinear"
        for n in proto.graph.node
        if n.op_type in ("Conv", "Gemm", "MatMul")
    }


def test_int8_calibration_methods_and_float_ends(real_windows, capsys):
    from brakedist.deploy.quantize import end_products, quantize_int8

    m = _randomised("resnet1d", real_windows)
    f32 = onnx_bytes(m, 6288)
    x = np.concatenate([real_windows[..., :6288], real_windows[..., -6288:]])
    ref = ort_session(f32, 1).run(None, {"x": x})[0]
    q = {}
    for method in ("minmax", "percentile", "entropy"):
        q[method] = onnx.load_from_string(quantize_int8(f32, x, method=method))
        got = ort_session(q[method].SerializeToString(), 1).run(None, {"x": x})[0]
        assert np.isfinite(got).all() and 0 < np.abs(got - ref).max() < 0.1 * np.ptp(ref)
        assert all(_dequantized_weights(q[method]).values())  # every product in int8
    assert capsys.readouterr().out == ""  # stdout stays `export --json`'s
    # Different ranges: the quantisation scales differ between methods.
    scales = {
        k: np.concatenate(
            [
                onnx.numpy_helper.to_array(t).ravel()
                for t in p.graph.initializer
                if "scale" in t.name
            ]
        )
        for k, p in q.items()
    }
    assert len(scales["minmax"]) == len(scales["percentile"]) > 0
    assert not np.array_equal(scales["minmax"], scales["percentile"])
    ends = onnx.load_from_string(quantize_int8(f32, x, keep_ends_float=True))
    first, last = end_products(onnx.load_from_string(f32))
    deq = _dequantized_weights(ends)
    assert [k for k, v in deq.items() if not v] == [first, last]
    assert sum(deq.values()) == len(deq) - 2
    with pytest.raises(ValueError, match="unknown calibration"):
        quantize_int8(f32, x, method="kl")


def test_export_bad_arguments_exit_2(run, tmp_path):
    res = runner.invoke(app, ["export", str(run), "--format", "tflite"])
    assert res.exit_code == 2 and "only onnx" in res.output
    res = runner.invoke(app, ["export", str(run), "--out", str(tmp_path / "m.bin")])
    assert res.exit_code == 2 and ".onnx" in res.output
    res = runner.invoke(app, ["export", str(tmp_path / "nowhere")])
    assert res.exit_code == 2 and "Traceback" not in res.output


@pytest.mark.slow
def test_inference_benchmark_smoke(tmp_path):
    """benchmarks/bench_inference.py --quick on one model writes the figures it promises."""
    import subprocess
    import sys

    out = tmp_path / "inference.json"
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_inference.py"
    subprocess.run(
        [sys.executable, str(script), "--quick", "--models", "linear", "--out", str(out)],
        check=True,
        capture_output=True,
        timeout=600,
    )
    res = json.loads(out.read_text())
    assert res["sgemm_1thread_gflops"] > 0
    rows = res["models"]["linear"]["rows"]
    assert {(r["engine"], r["threads"]) for r in rows} == {
        (e, t) for e in ("torch", "ort_fp32", "ort_fp32_conv1d", "ort_int8") for t in (1, 2)
    }
    for r in rows:
        assert r["batch1"]["p99_ms"] >= r["batch1"]["p50_ms"] > 0
        assert r["batch_n"]["fraction_of_sgemm_1thread"] > 0
    mem = res["predict_memory_onnx_resnet1d"]
    assert [m["rc"] for m in mem] == [0, 0] and mem[1]["csv_mb"] > mem[0]["csv_mb"]


def test_parity_allows_fp32_rounding_that_grows_with_the_output_and_nothing_more():
    ref = np.array([20.0, 143.0])
    assert parity_excess(ref + 1e-3, ref) <= 0  # the absolute part
    assert parity_excess(ref + [0.0, 2.4e-3], ref) <= 0  # 1e-3 + 1e-5 x 143 = 2.43e-3
    assert parity_excess(ref + [0.0, 2.5e-3], ref) > 0
    assert parity_excess(ref + [1.3e-3, 0.0], ref) > 0  # 20 ft: 1.2e-3 allowed
