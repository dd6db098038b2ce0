"""The coarse speed's out-of-session read, from 5 folds of sessions or from every other
session: ``ordertrack+context`` fitted both ways on tuning cars, scored on their fresh sets.

The tracker judges its fallback to the coarse speed on each training window's coarse speed
read from outside its session (``models.ordertrack.coarse.fit_coarse``). It was read from
neighbours in 5 group folds; it is now read from every other session, as a fresh session
meets the fitted tracker (the folds' spread still sets the fine search's width). This
study refits the tracker with the folds' read put back, beside the tracker as it is, on the
tuning cars (0 and 1 by default; report cars 101-105 when asked, to score the choice on cars
it was not made on), at each rate asked for, on the sets
``check_context_read.py --data`` caches (50 training sessions a car, 50 fresh a surface;
windows that do not overlap). The robustness table's 12-session rows under both reads are
its stored runs before and after the change (``results/robust_rows.json`` at each commit).

Run: ``.venv/bin/python benchmarks/studies/check_coarse_read.py [--cars 0 1]
[--rates 25000 1000] [--data DIR]`` (about 3 min a car and rate at 25 kHz on 2 quiet
cores). Writes benchmarks/studies/results/coarse_read_cars_0_1.json.
"""

from __future__ import annotations

import sys
import tempfile
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _provenance
from _cars import cars_parser, result_path  # noqa: E402
from _provenance import write_result  # noqa: E402
from check_context import _score  # noqa: E402
from check_context_read import scoring_set  # noqa: E402

READS = ("every other session", "folds")


@contextmanager
def folds_read():
    """``fit_coarse`` with the neighbours' out-of-session read from its 5 group folds (the
    rule before), the search width unchanged. A study's patch of the fit, undone on exit."""
    from sklearn.model_selection import GroupKFold

    import brakedist.models.ordertrack.fit as fit_mod
    from brakedist.models.ordertrack import coarse

    real = fit_mod.fit_coarse

    def patched(feats, lv, groups, cfg, mean, scale):
        cvp, sigma, arrays = real(feats, lv, groups, cfg, mean, scale)
        if cfg.coarse_k > 0:
            Z = (feats - mean) / scale
            for tr, te in GroupKFold(min(5, np.unique(groups).size)).split(Z, lv, groups):
                cvp[te] = coarse.knn_log_speed(Z[tr], lv[tr], Z[te], cfg.coarse_k)
        return cvp, sigma, arrays

    fit_mod.fit_coarse = patched
    try:
        yield
    finally:
        fit_mod.fit_coarse = real


def one(car: int, rate: float, root: Path) -> dict:
    """Both reads on one car at one rate."""
    from brakedist.models.contract import fit_windows

    c = scoring_set(car, rate, root)
    train, ttr, fresh, tte = c["train"], c["ttr"], c["fresh"], c["tte"]
    out = {"car_seed": car, "rate_hz": rate, "n_fresh_windows": len(tte), "reads": {}}
    for read in READS:
        with folds_read() if read == "folds" else nullcontext():
            model = fit_windows("ordertrack+context", train, ttr)
        out["reads"][read] = _score(model, train, ttr, fresh, tte)
        print(car, rate, read, out["reads"][read], flush=True)
    return out


def summary(runs: list[dict]) -> dict:
    """Per rate and read, the mean over cars of the ratio to the oracle."""
    out: dict = {}
    for rate in sorted({r["rate_hz"] for r in runs}):
        at = [r for r in runs if r["rate_hz"] == rate]
        out[f"{rate:g}"] = {
            read: float(np.mean([r["reads"][read]["ratio_to_oracle"] for r in at]))
            for read in READS
        }
    return out


def main() -> None:
    ap = cars_parser(__doc__)
    a = ap.parse_args()
    out = result_path(a, "coarse_read")
    result = {
        "what": "ordertrack+context with the coarse speed's out-of-session read from every "
        "other session (as it is) and from 5 group folds (before), on tuning cars' fresh sets",
        "tuned_on": "car seeds 0 and 1 (the choice was made on them); 101-105 are report cars",
        "runs": [],
    }
    with tempfile.TemporaryDirectory(prefix="brakedist-coarse-read-") as tmp:
        root = a.data or Path(tmp)
        for car in a.cars:
            for rate in a.rates:
                result["runs"].append(one(car, rate, root))
                result["mean_ratio_to_oracle"] = summary(result["runs"])
                write_result(out, result)


if __name__ == "__main__":
    main()
