"""The robustness table (``experiments.robust.robustness``, as ``reproduce`` runs it) on the
default profile's settings, every row or those named, with each row's wall time.

The rows train and test the order tracker under changed physics or a lower sample rate: the
training set is seed 0 (car 0), the test set seed 500 of the same car, 12 sessions per surface
each (the default profile's ``robust_sessions``). Nothing is tuned here: each row is one fit
and one test. Each row's ``seconds`` holds the simulation and fit it is the first row to need
(the baseline carries the shared training set, which the test-time-only and sample-rate rows
reuse), so the rows' seconds add up to what they cost ``make demo``.

Usage: python benchmarks/robust_rows.py [--rows NAME ...] [--out FILE]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from _provenance import RESULTS, write_result

from brakedist.experiments.profiles import get_profile
from brakedist.experiments.robust import ROBUSTNESS, robustness


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", nargs="+", help="row names (default: every row)")
    ap.add_argument("--profile", default="default", help="whose sessions and settings")
    ap.add_argument("--out", type=Path, default=RESULTS / "robust_rows.json")
    args = ap.parse_args()
    prof = get_profile(args.profile)
    names = args.rows or [r.name for r in ROBUSTNESS]
    unknown = set(names) - {r.name for r in ROBUSTNESS}
    if unknown:
        ap.error(f"unknown rows: {', '.join(sorted(unknown))}")
    rows = tuple(r for r in ROBUSTNESS if r.name in names)
    t0 = time.perf_counter()
    skipped: list = []
    out = robustness(rows, prof.sim, *prof.robust_sessions, seed=0, progress=True, skipped=skipped)
    record = {
        "what": __doc__.split("\n\n")[0].replace("\n", " "),
        "profile": prof.name,
        "sessions_per_surface": {"train": prof.robust_sessions[0], "test": prof.robust_sessions[1]},
        "seed": 0,
        "total_s": round(time.perf_counter() - t0, 1),
        "rows": out,
        "not_fitted": skipped,
    }
    write_result(args.out, record)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
