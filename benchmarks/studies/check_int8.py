"""int8 against float on trained runs' test windows, for each way of calibrating the ranges.

For each run (``--runs``): the float export and an int8 one per variant, all scored on the
same test windows the export's sidecar uses (up to 512 of the run's test split), their MAE
change against float, the mean and largest |int8 - float| per window and the mean shift.
Variants (``--variants``; ``+`` joins options):

- ``minmax`` / ``percentile`` (the 99.999th, the export's) / ``entropy``: the range method;
- ``ends``: the first and last product left in float (``keep_ends_float``);
- ``all``: every training window calibrates, not the export's 128.

Results: benchmarks/studies/results/int8_calibrations.json (the goal: within 0.1 ft of float).

Run: ``nice .venv/bin/python benchmarks/studies/check_int8.py --runs RUN ... [--variants ...]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import brakedist.deploy.export as export
from brakedist.deploy.onnx_graph import onnx_bytes
from brakedist.deploy.quantize import METHOD, PERCENTILE, quantize_int8
from brakedist.deploy.runtime import TorchPredictor
from brakedist.runfolder import load_run

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _provenance
from _provenance import write_result  # noqa: E402

OUT = Path(__file__).parent / "results" / "int8_calibrations.json"
DEFAULT_VARIANTS = ["minmax", "percentile", "percentile+ends", "minmax+all", "percentile+all"]


def _windows(spec, length: int, n_cal: int) -> dict:
    """The export's windows of a run with ``n_cal`` calibration windows (test: the same)."""
    keep = export.N_CALIBRATION
    export.N_CALIBRATION = n_cal
    try:
        return export._run_windows(spec, length, False)
    finally:
        export.N_CALIBRATION = keep


def check_run(run: Path, variants: list[str]) -> dict:
    tp = TorchPredictor(run)
    L = tp.contract.window_length
    spec, _ = load_run(tp.ckpt_path.parent)
    base = _windows(spec, L, export.N_CALIBRATION)
    every = _windows(spec, L, 1 << 30) if any("all" in v for v in variants) else None
    # The test windows are drawn after the calibration ones: the same only while the test
    # split is no larger than N_TEST (then all of it is used).
    same_test = every is None or np.array_equal(base["test"], every["test"])
    xt, yt = base["test"], base["test_labels"]
    f32 = onnx_bytes(tp.module, L)
    p32 = export._run_ort(f32, xt)
    mae32 = float(np.abs(p32 - yt).mean())
    rows = []
    for v in variants:
        parts = v.split("+")
        method = next((p for p in parts if p in ("minmax", "percentile", "entropy")), METHOD)
        cal = (every if "all" in parts else base)["calibration"]
        t = time.perf_counter()
        q = quantize_int8(f32, cal, method=method, keep_ends_float="ends" in parts)
        seconds = time.perf_counter() - t
        p8 = export._run_ort(q, xt)
        mae8 = float(np.abs(p8 - yt).mean())
        rows.append(
            {
                "variant": v,
                "calibration_windows": len(cal),
                "mae_ft_int8": mae8,
                "mae_change_ft": mae8 - mae32,
                "within_0_1_ft": bool(abs(mae8 - mae32) <= 0.1),
                "mean_abs_diff_ft": float(np.abs(p8 - p32).mean()),
                "max_abs_diff_ft": float(np.abs(p8 - p32).max()),
                "mean_shift_ft": float((p8 - p32).mean()),
                "quantize_seconds": seconds,
            }
        )
        print(f"{run}  {v:22s} {mae8 - mae32:+.4f} ft", flush=True)
    return {
        "run": str(run),
        "model": tp.contract.model,
        "seed": spec.seed,
        "preset": spec.preset,
        "test_windows": len(xt),
        "same_test_windows_for_all": same_test,
        "mae_ft_float": mae32,
        "variants": rows,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", nargs="+", type=Path, required=True, help="trained run folders")
    ap.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS)
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args()
    t0 = time.perf_counter()
    res = {
        "what": "int8 MAE change against float on each run's test windows, per calibration",
        "export_default": {"method": METHOD, "percentile": PERCENTILE},
        "runs": [check_run(r, a.variants) for r in a.runs],
    }
    res["seconds"] = time.perf_counter() - t0
    res["note"] = "2 shared cores: quantize_seconds are upper bounds"
    write_result(a.out, res)


if __name__ == "__main__":
    main()
