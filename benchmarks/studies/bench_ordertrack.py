"""The order tracker's template search: FFT cross-correlation against the shift-by-shift sum.

``logspec.shift_scores`` scores every shift of a window against a template (about 1,000
shifts, 3 axes, a band of about 3,000 log-frequency bins). ``method="direct"`` sums each
shift's products in turn; ``"fft"`` (the default) computes all shifts as one FFT product a
window. This script times both side by side in one run, interleaved, on the default
protocol's data set (car 0, simulated into a temporary folder): the fit on all 50 sessions'
windows, prediction of a batch, and prediction one window at a time (what a stream does),
and checks that both give the same speeds, flags and distances.

Run: ``.venv/bin/python benchmarks/studies/bench_ordertrack.py [--rounds 2] [--out JSON]``
(about 4 min on 2 cores; writes benchmarks/studies/results/ordertrack_fft_vs_direct.json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _provenance
from _provenance import write_result  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds per method")
    ap.add_argument(
        "--out",
        type=Path,
        default=Path(__file__).parent / "results" / "ordertrack_fft_vs_direct.json",
    )
    args = ap.parse_args()
    import brakedist.models.ordertrack.logspec as logspec
    import brakedist.models.ordertrack.match as match
    from brakedist.data import build_windows, gather, load_dataset
    from brakedist.models.contract import fit_windows
    from brakedist.sim import ProtocolConfig, simulate_dataset

    fft = logspec.shift_scores

    def direct(*a, **_k):
        return fft(*a, method="direct")

    with tempfile.TemporaryDirectory(prefix="bench-ot-") as tmp:
        ds = load_dataset(
            simulate_dataset(Path(tmp) / "d", ProtocolConfig(seed=0, car_seed=0), progress=False),
            progress=False,
        )
        table = build_windows(ds, range(ds.n_sessions), 6288)
        X = gather(ds, build_windows(ds, range(0, ds.n_sessions, 5), 6288))
        times = {
            m: {"fit_s": [], "batch_ms_per_window": [], "single_ms": []} for m in ("direct", "fft")
        }
        det = {}
        for _ in range(args.rounds):
            for name, f in (("direct", direct), ("fft", fft)):
                logspec.shift_scores = match.shift_scores = f  # best_shift reads logspec's
                t = time.perf_counter()
                tracker = fit_windows("ordertrack", ds, table)
                times[name]["fit_s"].append(time.perf_counter() - t)
                t = time.perf_counter()
                det[name] = tracker.predict_details(X)
                times[name]["batch_ms_per_window"].append((time.perf_counter() - t) / len(X) * 1e3)
                t = time.perf_counter()
                for i in range(40):
                    tracker.predict_details(X[i : i + 1])
                times[name]["single_ms"].append((time.perf_counter() - t) / 40 * 1e3)
                print(name, {k: round(v[-1], 2) for k, v in times[name].items()}, flush=True)
        logspec.shift_scores = match.shift_scores = fft
    a, b = det["direct"], det["fft"]
    best = {m: {k: min(v) for k, v in t.items()} for m, t in times.items()}
    rec = {
        "what": "ordertrack fit (50 sessions' windows) and prediction, shift_scores by FFT vs "
        "shift by shift, interleaved rounds in one run; best of the rounds",
        "command": f"benchmarks/studies/bench_ordertrack.py --rounds {args.rounds}",
        "machine": {
            "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
        },
        "fit_windows": len(table),
        "predict_windows": len(X),
        "times": times,
        "best": best,
        "speedup_fft": {k: round(best["direct"][k] / best["fft"][k], 2) for k in best["fft"]},
        "same_result": {
            "max_rel_speed_diff": float(np.max(np.abs(a["speed_mps"] / b["speed_mps"] - 1))),
            "ood_equal_share": float((a["ood"] == b["ood"]).mean()),
            "max_distance_diff_ft": float(np.max(np.abs(a["distance_ft"] - b["distance_ft"]))),
        },
        "note": "shared 2-core machine: wall times are noisy upper bounds; the ratio is "
        "measured side by side",
    }
    print(json.dumps({"speedup_fft": rec["speedup_fft"], "same_result": rec["same_result"]}))
    write_result(args.out, rec)


if __name__ == "__main__":
    main()
