"""Inference speed of every registered model: torch vs ONNX Runtime fp32 vs int8.

For each model (random weights: speed does not depend on their values), on 1 and 2 threads:

- latency p50/p99 of one window (batch 1);
- throughput at batch 256 (resnet2d: 32, its 846 M MACs a window make 256 a minute-long
  pass), as one call and, for ONNX Runtime, as the runtime calls it (``ORT_CHUNK`` windows
  a call);
- achieved GFLOP/s (the registry's MACs x 2 FLOP) over a one-thread fp32 sgemm
  (2048 x 2048, torch) measured in the same run (before and after the models).

Engines: ``torch``; ``ort_fp32`` (the export as ``brakedist export`` writes it: 1D
convolution stacks run as 2D ones, BatchNorm folded into the convolutions);
``ort_fp32_conv1d`` (the plain 1D export, BatchNorm folded too, for comparison);
``ort_int8`` (static QDQ quantisation of ``ort_fp32``, calibrated on the same noise windows;
its GFLOP/s count int8 multiply-adds, so its fraction of an fp32 sgemm is not a like-for-like
efficiency).

Then the peak RSS of ``brakedist predict MODEL.onnx`` (a child process's ``ru_maxrss``)
against the session file's size, and, with ``--runs``, for each trained run: the int8
export's MAE against float on the run's test windows and its speed-up, and
import-to-first-prediction time of the ONNX path against the torch path.

Wall times on shared cores are noisy upper bounds. Results: benchmarks/results/inference.json.

Run: ``.venv/bin/python benchmarks/bench_inference.py [--quick] [--runs RUN ...]``
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _provenance import write_result

from brakedist.data.writer import write_session_csv
from brakedist.deploy.export import export_run, onnx_bytes, quantize_int8
from brakedist.deploy.runtime import (
    AXES,
    ORT_CHUNK,
    SIDECAR_FORMAT,
    ort_session,
)
from brakedist.errors import InputError
from brakedist.models.registry import model_info, model_names
from brakedist.train.module import BrakeRegressor

HERE = Path(__file__).parent
FS = 25_000.0


def sgemm_gflops(repeats: int) -> float:
    """One-thread fp32 matrix product (2048^3), best of ``repeats``."""
    return max(_sgemm_once() for _ in range(repeats + 1))


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _latency(fn, reps: int) -> dict:
    fn()  # warm-up
    ts = np.array([_timed(fn) for _ in range(reps)]) * 1e3
    return {
        "p50_ms": float(np.percentile(ts, 50)),
        "p99_ms": float(np.percentile(ts, 99)),
        "reps": reps,
    }


_A, _B = torch.randn(2048, 2048), torch.randn(2048, 2048)


def _sgemm_once() -> float:
    """One-thread fp32 sgemm GFLOP/s of one 2048^3 product (threads restored after)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return 2 * 2048**3 / _timed(lambda: _A @ _B) / 1e9
    finally:
        torch.set_num_threads(threads)


def _throughput(fn, n: int, macs: int, reps: int) -> dict:
    """Best of ``reps`` passes, each right after a one-thread sgemm: the load of a shared
    machine changes by 2x within minutes, so the ratio is taken side by side."""
    fn_s, sg = [], []
    for _ in range(reps):
        sg.append(_sgemm_once())
        fn_s.append(_timed(fn))
    best = min(fn_s)
    gflops = 2 * macs * n / best / 1e9
    return {
        "windows_per_s": n / best,
        "gflops": gflops,
        "seconds": best,
        "sgemm_1thread_gflops_beside": max(sg),
        "fraction_of_sgemm_1thread": gflops / max(sg),
    }


def bench_model(name: str, quick: bool) -> dict:
    info = model_info(name)
    L, macs = info.default_length, info.macs
    torch.manual_seed(0)
    m = BrakeRegressor(name, L, FS, [0.0, 0.0, 1.0], [0.1, 0.1, 0.1]).eval()
    rng = np.random.default_rng(0)
    big = name == "resnet2d"
    n = 32 if big else 256
    x = rng.normal(0, 0.1, (n, 3, L)).astype(np.float32)
    x1 = x[:1]
    f32 = onnx_bytes(m, L)
    f32_1d = onnx_bytes(m, L, conv2d=False)
    i8 = quantize_int8(f32, x[:32])
    reps_lat = (3 if big else 10) if quick else (5 if big else 30)
    reps_thr = 2 if (quick or big) else 3
    out = {"macs": macs, "length": L, "throughput_batch": n, "ort_chunk": ORT_CHUNK, "rows": []}
    xt, xt1 = torch.from_numpy(x), torch.from_numpy(x1)
    for threads in (1, 2):
        torch.set_num_threads(threads)
        with torch.inference_mode():
            m(xt[:2])
            row = {
                "engine": "torch",
                "threads": threads,
                "batch1": _latency(lambda: m(xt1), reps_lat),
                "batch_n": _throughput(lambda: m(xt), n, macs, reps_thr),
            }
        out["rows"].append(row)
        for engine, model in (("ort_fp32", f32), ("ort_fp32_conv1d", f32_1d), ("ort_int8", i8)):
            s = ort_session(model, threads)

            def call(b, s=s):
                return s.run(None, {"x": b})

            def chunked(s=s):
                for i in range(0, n, ORT_CHUNK):
                    s.run(None, {"x": x[i : i + ORT_CHUNK]})

            call(x[:2])
            row = {
                "engine": engine,
                "threads": threads,
                "batch1": _latency(lambda call=call: call(x1), reps_lat),
                "batch_n": _throughput(lambda call=call: call(x), n, macs, reps_thr),
                "batch_n_chunked": _throughput(chunked, n, macs, reps_thr),
            }
            out["rows"].append(row)
    return out


def _write_model(dirpath: Path, name: str) -> Path:
    """An exported random-weight model with its sidecar (no run needed)."""
    info = model_info(name)
    torch.manual_seed(0)
    m = BrakeRegressor(name, info.default_length, FS, [0.0, 0.0, 1.0], [0.1, 0.1, 0.1]).eval()
    path = dirpath / f"{name}.onnx"
    path.write_bytes(onnx_bytes(m, info.default_length))
    contract = {
        "sample_rate": FS,
        "window_length": info.default_length,
        "axes": AXES,
        "units": "g",
        "label_unit": "ft",
        "model": name,
        "data_sha256": None,
        "version": "bench",
    }
    path.with_suffix(".json").write_text(
        json.dumps({"format": SIDECAR_FORMAT, "contract": contract})
    )
    return path


CHILD = (
    "import resource, sys\n"
    "from brakedist.cli import main\n"
    "sys.argv = ['brakedist', 'predict', sys.argv[1], sys.argv[2], '--json']\n"
    "try:\n    main()\nexcept SystemExit:\n    pass\n"
    # VmHWM, not ru_maxrss: Linux's ru_maxrss keeps the forking parent's peak across exec.
    "hwm = [ln for ln in open('/proc/self/status') if ln.startswith('VmHWM')]\n"
    "kb = int(hwm[0].split()[1]) if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
    "print('MAXRSS', kb, file=sys.stderr)\n"
)


def predict_memory(model: Path, tmp: Path, seconds: list[float]) -> list[dict]:
    rows = []
    for sec in seconds:
        csv = tmp / f"s{sec:g}.csv"
        rng = np.random.default_rng(1)
        write_session_csv(csv, rng.normal(0, 0.05, (int(sec * FS), 3)).astype(np.float32), FS)
        r = subprocess.run(
            [sys.executable, "-c", CHILD, str(model), str(csv)], capture_output=True, text=True
        )
        kb = int(r.stderr.rsplit("MAXRSS", 1)[1].split()[0])
        rows.append(
            {
                "seconds": sec,
                "csv_mb": csv.stat().st_size / 1e6,
                "peak_rss_mb": kb / 1024,
                "rc": r.returncode,
            }
        )
        csv.unlink()
    return rows


FIRST = (
    "import time, sys\n"
    "t = time.perf_counter()\n"
    "import numpy as np\n"
    "from brakedist.deploy.runtime import load_predictor\n"
    "p = load_predictor(sys.argv[1])\n"
    "p.predict(np.zeros((1, 3, p.contract.window_length), np.float32))\n"
    "heavy = 'torch' in sys.modules\n"
    "print(time.perf_counter() - t, heavy)\n"
)


def first_prediction(path: Path, reps: int) -> dict:
    """Import-to-first-prediction in a fresh interpreter (best of ``reps``), and process wall."""
    inner, wall, heavy = [], [], None
    for _ in range(reps):
        t = time.perf_counter()
        r = subprocess.run(
            [sys.executable, "-c", FIRST, str(path)], capture_output=True, text=True, check=True
        )
        wall.append(time.perf_counter() - t)
        a, b = r.stdout.split()
        inner.append(float(a))
        heavy = b == "True"
    return {
        "import_to_first_prediction_s": min(inner),
        "process_wall_s": min(wall),
        "imported_torch": heavy,
    }


def bench_runs(runs: list[Path], tmp: Path, reps: int) -> list[dict]:
    rows = []
    for run in runs:
        side = export_run(run, tmp / f"{run.parts[-3]}.int8.onnx", int8=True)
        f32 = export_run(run, tmp / f"{run.parts[-3]}.onnx")
        rows.append(
            {
                "run": str(run),
                "model": side["contract"]["model"],
                "parity_max_abs_diff_ft": f32["parity"]["max_abs_diff_ft"],
                "int8": side["quantization"],
                "first_prediction_onnx": first_prediction(Path(f32["model_file"]), reps),
                "first_prediction_torch": first_prediction(run, reps),
            }
        )
    return rows


def bench_ordertrack(path: Path, quick: bool) -> dict:
    """The NumPy/SciPy ordertrack model (no export): latency and throughput, its MACs."""
    from brakedist.deploy.runtime import OrderTrackPredictor

    p = OrderTrackPredictor(path)
    L = p.contract.window_length
    x = np.random.default_rng(0).normal(0, 0.1, (256, 3, L)).astype(np.float32)
    macs = p.tracker.macs_per_window(L)
    return {
        "model_file": str(path),
        "macs": macs,
        "batch1": _latency(lambda: p.predict(x[:1]), 10 if quick else 30),
        "batch_n": _throughput(lambda: p.predict(x), 256, macs["total"], 1 if quick else 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a smoke run (fewer repeats)")
    ap.add_argument("--models", nargs="*", default=None, help="default: every model")
    ap.add_argument(
        "--runs",
        nargs="*",
        type=Path,
        default=[],
        help="trained run folders: int8 MAE, import-to-first-prediction",
    )
    ap.add_argument(
        "--ordertrack",
        type=Path,
        default=None,
        help="a fitted ordertrack model.npz: its MACs and latency beside the CNNs'",
    )
    ap.add_argument("--out", type=Path, default=HERE / "results" / "inference.json")
    args = ap.parse_args()
    names = args.models or model_names()
    t0 = time.perf_counter()
    sgemm = sgemm_gflops(3 if args.quick else 5)
    res = {
        "machine": platform.processor() or platform.machine(),
        "quick": args.quick,
        "sgemm_1thread_gflops": sgemm,
        "models": {},
    }
    for name in names:
        print(f"== {name}", flush=True)
        res["models"][name] = bench_model(name, args.quick)
    res["sgemm_1thread_gflops_after"] = sgemm_gflops(3 if args.quick else 5)
    if args.ordertrack is not None:
        try:
            res["ordertrack"] = bench_ordertrack(args.ordertrack, args.quick)
        except InputError as err:  # e.g. a model.npz of an older format
            res["ordertrack"] = {"error": str(err)}
    with tempfile.TemporaryDirectory(prefix="bench-inf-") as tmp:
        tmp = Path(tmp)
        model = _write_model(tmp, "resnet1d")
        res["predict_memory_onnx_resnet1d"] = predict_memory(
            model, tmp, [2, 8] if args.quick else [2, 8, 32]
        )
        res["runs"] = bench_runs(args.runs, tmp, 1 if args.quick else 2)
    res["seconds"] = time.perf_counter() - t0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_result(args.out, res)
    for name, r in res["models"].items():
        for row in r["rows"]:
            thr = row.get("batch_n_chunked", row["batch_n"])
            print(
                f"{name:13s} {row['engine']:8s} t={row['threads']} "
                f"b1 p50 {row['batch1']['p50_ms']:8.2f} ms  "
                f"b{r['throughput_batch']} {row['batch_n']['gflops']:6.1f} GFLOP/s"
                f" (chunked {thr['gflops']:6.1f}, {thr['fraction_of_sgemm_1thread']:.0%} sgemm)"
            )
    print(
        f"sgemm 1 thread {sgemm:.1f} / {res['sgemm_1thread_gflops_after']:.1f} GFLOP/s; "
        f"{res['seconds']:.0f} s -> {args.out}"
    )


if __name__ == "__main__":
    main()
