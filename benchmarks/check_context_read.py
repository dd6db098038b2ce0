"""Which tracker reads a window with little context best: the evidence for ``context_read_s``.

``ordertrack+context`` fits its context tracker on the training windows with at least
``context_min_s`` (0.5 s) of context. This script asks, per car and rate, how each of its two
trackers reads the fresh windows by how much context they hold (0 s: a span's first window;
0.25 s: its second; 0.5-0.8 s; more): the quarter-second (window) tracker, and the context
tracker given the same windows with their context. The setting (a window with a quarter
second of context or more is read by the context tracker) was chosen on car 0 and checked
on car 1; neither is a car the family's report (``check_context.py``, cars 101-105) uses.

Per car: the default protocol's 50 sessions (seed N, car N) to fit on, 100 fresh sessions
(seed N + 1000) to score on, windows that do not overlap (hop = length), resampled with
``brakedist import`` for a rate under 25 kHz. Scores: MAE over the oracle's (truth.csv's
expected distance) on the same windows, and the speed RMSE against truth.csv.

Usage: python benchmarks/check_context_read.py [--cars 0 1] [--rates 25000 1000]
           [--data DIR] [--out FILE]
(about 5 min a car to simulate, 1 min a fit, on 2 cores.)
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from _provenance import RESULTS, write_result

#: Context held, s: the buckets the fresh windows fall in (hop = length: 0, 0.25, 0.5, ...).
BUCKETS = ((0.0, 0.01), (0.2, 0.5), (0.5, 0.8), (0.8, 2.0))
MPH = 0.44704


def data_sets(car: int, rate: float, root: Path):
    """The car's training and fresh sets at ``rate`` (simulated once, cached under root)."""
    from brakedist.data import load_dataset
    from brakedist.data.convert import import_dataset
    from brakedist.sim import ProtocolConfig, SimParams, simulate_dataset

    out = []
    plans = (
        ("train", ProtocolConfig(seed=car, car_seed=car)),
        ("fresh", ProtocolConfig(sessions_per_surface=50, seed=car + 1000, car_seed=car)),
    )
    for name, cfg in plans:
        base = root / f"{name}{car}"
        if not (base / "data_entry.csv").is_file():
            simulate_dataset(base, cfg, SimParams(), progress=False)
        at = base if rate == cfg.sample_rate else root / f"{name}{car}@{rate:g}"
        if not at.exists():
            import_dataset(base, at, sample_rate=rate)
        out.append(load_dataset(at))
    return out


def scoring_set(car: int, rate: float, root: Path) -> dict:
    """A car's sets at ``rate``, their windows (the paper's length at that rate; fresh ones
    that do not overlap), the fresh labels, the references and the true speeds."""
    return scoring_set_of(*data_sets(car, rate, root), rate)


def scoring_set_of(train, fresh, rate: float) -> dict:
    """:func:`scoring_set` of two loaded sets at ``rate``."""
    from brakedist.data import build_windows
    from brakedist.experiments.scoring import references_on
    from brakedist.experiments.speed import true_speeds

    length = int(round(6288 * rate / 25000))
    ttr = build_windows(train, range(train.n_sessions), length)
    tte = build_windows(fresh, range(fresh.n_sessions), length, hop=length)
    return {
        "train": train, "fresh": fresh, "length": length, "ttr": ttr, "tte": tte,
        "y": fresh.labels[tte.session].astype(float),
        "refs": references_on(train, ttr, fresh, tte), "vt": true_speeds(fresh, tte),
    }  # fmt: skip


def fitted_reads(car: int, rate: float, root: Path):
    """A car's scoring set (:func:`scoring_set`, with each fresh window's oracle error as
    ``oracle``), ``ordertrack+context`` fitted on its training windows, the fresh windows
    with their context, the context each holds (s) and the model's reads of them."""
    from brakedist.data import gather
    from brakedist.models.contract import fit_windows
    from brakedist.models.ordertrack.context import held_samples

    c = scoring_set(car, rate, root)
    model = fit_windows("ordertrack+context", c["train"], c["ttr"])
    x = gather(c["fresh"], c["tte"], model.context_samples)
    c["oracle"] = np.abs(c["refs"]["oracle"] - c["y"])
    held = np.maximum(held_samples(x) - model.window_length, 0) / model.sample_rate
    return c, model, x, held, model.predict_details(x)


def one(car: int, rate: float, root: Path) -> dict:
    """Both trackers of a fitted ``ordertrack+context`` on a car's fresh windows, by context."""
    c, model, x, held, whole = fitted_reads(car, rate, root)
    y, vt, oracle = c["y"], c["vt"], c["oracle"]
    rows = []
    for lo, hi in BUCKETS:
        m = (held >= lo) & (held < hi)
        if not m.any():
            continue
        row = {"context_s": [lo, hi], "windows": int(m.sum())}
        reads = {
            "window": model._details(x[m][..., model.context_samples :]),
            "context": model.context._details(x[m]),
            "as_fitted": {k: v[m] for k, v in whole.items()},
        }
        for name, d in reads.items():
            row[name] = {
                "ratio_to_oracle": float(
                    np.mean(np.abs(d["distance_ft"] - y[m])) / oracle[m].mean()
                ),
                "speed_rmse_mph": float(np.sqrt(np.mean((d["speed_mps"] - vt[m]) ** 2)) / MPH),
            }
        rows.append(row)
        print(car, rate, row, flush=True)
    total = float(np.mean(np.abs(whole["distance_ft"] - y)) / oracle.mean())
    return {"car_seed": car, "rate_hz": rate, "ratio_to_oracle": total, "by_context": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cars", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--rates", type=float, nargs="+", default=[25000.0, 1000.0])
    ap.add_argument("--data", type=Path, default=None, help="cache the simulated sets here")
    ap.add_argument("--out", type=Path, default=RESULTS / "context_read.json")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = a.data or Path(tmp)
        runs = [one(c, r, root) for c in a.cars for r in a.rates]
    out = {
        "what": "ordertrack+context's two trackers on fresh windows, by context held",
        "tuned_on": "car 0 (checked on car 1)",
        "runs": runs,
    }
    print("wrote", write_result(a.out, out))


if __name__ == "__main__":
    main()
