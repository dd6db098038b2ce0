"""The context tracker's ood floor by the signal a window holds, or one floor for all:
``ordertrack+context`` fitted once a car and rate, its fresh windows read both ways.

The context tracker's ``ood`` floor was the ``ood_quantile`` of out-of-session scores of
training windows with at least ``context_min_s`` of context, applied alike to every window it
reads; a window at a span's start holds less and scores lower, so it fell under the floor far
more often and took the coarse speed where its fine one was the better
(``models.ordertrack.context.context_floor``). The tracker now lowers the floor of windows that
hold less by what the training windows that hold as little score (``floor_context`` in its
state). This study fits the tracker once and reads each fresh set with ``floor_context`` as
fitted and with it removed (the one floor, as before), on the tuning cars (0 and 1 by
default; report cars 101-105 when asked, to score the choice on cars it was not made on) on
the sets ``check_context_read.py --data`` caches (50 training sessions a car, 50 fresh a
surface; windows that do not overlap), and with ``--robust`` on car 0's robustness sets
(12 + 12 sessions a surface, as ``check_low_rate_surfaces.py`` makes them). Each read is
scored whole, on the windows with 0.25-0.8 s of context (the span's start), and after the
vehicle check.

Run: ``.venv/bin/python benchmarks/studies/check_context_floor.py [--cars 0 1]
[--rates 25000 1000] [--robust 25000 1000 500] [--data DIR]`` (about 1 min a car and rate at
25 kHz on 2 quiet cores, once the sets are cached). Writes
benchmarks/studies/results/context_floor_cars_0_1.json.
"""

from __future__ import annotations

import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _provenance
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _cars import cars_parser, result_path  # noqa: E402
from _provenance import write_result  # noqa: E402
from check_context_read import scoring_set, scoring_set_of  # noqa: E402
from check_low_rate_surfaces import sets as robust_sets  # noqa: E402

FLOORS = ("by context held", "one floor")
#: The span's start: windows with this much context (s), read by the context tracker.
START_S = (0.25, 0.8)


def _scores(model, c: dict, floor: str) -> dict:
    """One read of the fresh windows of ``c`` (a :func:`scoring_set`-like dict)."""
    from brakedist.data import gather
    from brakedist.models.ordertrack.vehicle_check import apply_vehicle_check
    from brakedist.units import MPH

    sub, kept = model.context, model.context.state
    if floor == "one floor":
        sub.state = replace(kept, floor_context=None)
    try:
        det = model.predict_details(gather(c["fresh"], c["tte"], model.context_samples))
    finally:
        sub.state = kept
    checked, verdict = apply_vehicle_check(det, model.config)
    y, oracle = c["y"], c["refs"]["oracle"]
    start = (det["context_s"] >= START_S[0]) & (det["context_s"] < START_S[1])

    def ratio(d, m):
        return float(
            np.mean(np.abs(d["distance_ft"][m] - y[m])) / np.mean(np.abs(oracle[m] - y[m]))
        )

    every = np.ones(len(y), bool)
    return {
        "ratio_to_oracle": ratio(det, every),
        "span_start_ratio_to_oracle": ratio(det, start),
        "after_vehicle_check": ratio(checked, every),
        "vehicle_refit": bool(verdict["refit"]),
        "speed_rmse_mph": float(np.sqrt(np.mean(((det["speed_mps"] - c["vt"]) / MPH) ** 2))),
        "ood_fraction": float(np.mean(det["ood"])),
        "span_start_ood_fraction": float(np.mean(det["ood"][start])),
        "span_start_fraction": float(np.mean(start)),
    }


def _robust_set(rate: float, root: Path) -> dict:
    """Car 0's robustness sets at ``rate`` as a :func:`scoring_set`."""
    return scoring_set_of(*robust_sets(rate, root), rate)


def one(c: dict, label: dict) -> dict:
    """Both floors on one set: one fit, two reads."""
    from brakedist.models.contract import fit_windows

    model = fit_windows("ordertrack+context", c["train"], c["ttr"])
    fc = model.context.state.floor_context
    out = {**label, "n_fresh_windows": len(c["tte"]), "floor_context": fc.tolist(), "floors": {}}
    for floor in FLOORS:
        out["floors"][floor] = _scores(model, c, floor)
        print(label, floor, out["floors"][floor], flush=True)
    return out


def summary(runs: list[dict]) -> dict:
    """Per set kind and rate, the mean over its runs of each floor's ratio to the oracle."""
    out: dict = {}
    for r in runs:
        key = f"{r['set']}@{r['rate_hz']:g}"
        out.setdefault(key, {f: [] for f in FLOORS})
        for f in FLOORS:
            out[key][f].append(r["floors"][f]["ratio_to_oracle"])
    return {k: {f: float(np.mean(v)) for f, v in d.items()} for k, d in out.items()}


def main() -> None:
    ap = cars_parser(__doc__, cars="*")
    ap.add_argument("--robust", type=float, nargs="*", default=[], help="car 0's 12-session sets")
    a = ap.parse_args()
    out = result_path(a, "context_floor")
    result = {
        "what": "ordertrack+context's fresh windows read with its ood floor by the signal "
        "each holds (as it is) and with one floor for all (before), one fit each",
        "tuned_on": "car seeds 0 and 1 and car 0's robustness sets (the choice was made on "
        "them); 101-105 are report cars",
        "runs": [],
    }
    with tempfile.TemporaryDirectory(prefix="brakedist-context-floor-") as tmp:
        for label, c in labelled_sets(a, a.data or Path(tmp)):
            result["runs"].append(one(c, label))
            result["mean_ratio_to_oracle"] = summary(result["runs"])
            write_result(out, result)


def labelled_sets(a, root: Path):
    """``(label, scoring set)`` of each set the options ask for: car 0's robustness sets at
    ``a.robust``'s rates first, then each of ``a.cars`` at each of ``a.rates``."""
    for rate in a.robust:
        yield {"set": "robust", "car_seed": 0, "rate_hz": rate}, _robust_set(rate, root)
    for car in a.cars:
        for rate in a.rates:
            yield {"set": "family", "car_seed": car, "rate_hz": rate}, scoring_set(car, rate, root)


if __name__ == "__main__":
    main()
