"""What a span's first windows could be read at: the window, context and coarse speeds, and
their plain blends, on windows with under 0.8 s of context.

On the family's report cars a window with more than 0.8 s of context reads within ~0.02 of
the true-speed floor; the excess sits in a span's first 0.8 s
(``results/context_read_report_cars.json``). This study asks, on tuning cars (0 and 1 by
default, never a report car), how those windows read by each of ``ordertrack+context``'s
speeds (the window tracker's, the context tracker's, the coarse speed from the window's band
levels, and from the context's) and by the mean of two or three of their distances, bucket
by bucket (0 s, 0.25 s, 0.5-0.8 s of context): whether a blend is a lead worth building
(with weights the fit would learn), not a setting. Nothing in the tracker changes.

Run: ``.venv/bin/python benchmarks/studies/check_span_start.py [--cars 0 1] [--data DIR]``
(about 2 min a car once its sets are cached in ``--data``, the layout of
``check_context_read.py``). Writes benchmarks/studies/results/span_start_cars_0_1.json.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _provenance
from _provenance import write_result  # noqa: E402
from check_context_read import fitted_reads  # noqa: E402

BUCKETS = ((0.0, 0.01), (0.2, 0.5), (0.5, 0.8))
BLENDS = {
    "window": ("window",),
    "context": ("context",),
    "coarse": ("coarse",),
    "coarse over the context": ("coarse_ctx",),
    "window+context": ("window", "context"),
    "window+coarse": ("window", "coarse"),
    "context+coarse": ("context", "coarse"),
    "all three": ("window", "context", "coarse"),
}


def one(car: int, root: Path) -> dict:
    c, model, x, held, whole = fitted_reads(car, 25000.0, root)
    y, oracle = c["y"], c["oracle"]
    rows = []
    for lo, hi in BUCKETS:
        m = (held >= lo) & (held < hi)
        win = model._details(x[m][..., model.context_samples :])
        ctx = model.context._details(x[m])
        dist = {
            "window": win["distance_ft"],
            "context": ctx["distance_ft"],
            "coarse": win["coarse_distance_ft"],
            "coarse_ctx": ctx["coarse_distance_ft"],
        }
        row = {"context_s": [lo, hi], "windows": int(m.sum())}
        row["as_fitted"] = float(np.abs(whole["distance_ft"][m] - y[m]).mean() / oracle[m].mean())
        for name, parts in BLENDS.items():
            d = np.mean([dist[p] for p in parts], axis=0)
            row[name] = float(np.abs(d - y[m]).mean() / oracle[m].mean())
        rows.append(row)
        print(car, row, flush=True)
    total = float(np.abs(whole["distance_ft"] - y).mean() / oracle.mean())
    return {"car_seed": car, "ratio_to_oracle": total, "by_context": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cars", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--data", type=Path, default=None, help="cache the simulated sets here")
    default_out = Path(__file__).resolve().parent / "results" / "span_start_cars_0_1.json"
    ap.add_argument("--out", type=Path, default=default_out)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        runs = [one(car, a.data or Path(tmp)) for car in a.cars]
    record = {
        "what": __doc__.split("\n\n")[0].replace("\n", " "),
        "cars": a.cars,
        "blends": {k: list(v) for k, v in BLENDS.items()},
        "runs": runs,
    }
    print("wrote", write_result(a.out, record))


if __name__ == "__main__":
    main()
