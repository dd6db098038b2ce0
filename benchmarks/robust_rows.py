"""The robustness table (``experiments.robust.robustness``, as ``reproduce`` runs it) on the
default profile's settings, every row or those named, with each row's wall time.

The rows train and test the order tracker under changed physics or a lower sample rate: the
training set is seed 0 (car 0), the test set seed 500 of the same car, 12 sessions per surface
each (the default profile's ``robust_sessions``). Nothing is tuned here: each row is one fit
and one test. Each row's ``seconds`` holds the simulation and fit it is the first row to need
(the baseline carries the shared training set, which the test-time-only and sample-rate rows
reuse), so the rows' seconds add up to what they cost ``make demo``.

Each row holds both trackers: ``ordertrack`` at its top level and ``ordertrack+context``
under ``context``; a tracker that cannot be fitted at a row's rate has ``not_fitted``.
``--existing RUN`` takes the rows from a finished reproduction (``make demo``'s
``runs/demo/results.json``: the same function, the same seeds) instead of running them again.

Usage: python benchmarks/robust_rows.py [--rows NAME ...] [--existing RUN] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from _provenance import RESULTS, write_result

from brakedist.experiments.profiles import get_profile
from brakedist.experiments.robust import ROBUSTNESS, robustness


def _existing_total(rows: list[dict], results: dict, every: bool) -> float | None:
    """Seconds the rows cost in a finished run: the sum of their own ``seconds`` where each
    has one; else the run's robustness stage (rows run side by side in a pool carry none),
    which is theirs only when every row is taken; else None (unknown, not 0)."""
    if rows and all(r.get("seconds") is not None for r in rows):
        return round(sum(float(r["seconds"]) for r in rows), 1)
    stage = results.get("timings", {}).get("robustness_s")
    return round(float(stage), 1) if every and stage is not None else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", nargs="+", help="row names (default: every row)")
    ap.add_argument("--profile", default="default", help="whose sessions and settings")
    ap.add_argument("--existing", type=Path, help="a finished reproduction folder to read")
    ap.add_argument("--out", type=Path, default=RESULTS / "robust_rows.json")
    args = ap.parse_args()
    prof = get_profile(args.profile)
    names = args.rows or [r.name for r in ROBUSTNESS]
    unknown = set(names) - {r.name for r in ROBUSTNESS}
    if unknown:
        ap.error(f"unknown rows: {', '.join(sorted(unknown))}")
    rows = tuple(r for r in ROBUSTNESS if r.name in names)
    t0 = time.perf_counter()
    if args.existing is not None:
        results = json.loads((args.existing / "results.json").read_text())
        out = [r for r in results["robustness"] if r["name"] in names]
        total = _existing_total(out, results, every=len(out) == len(results["robustness"]))
    else:
        out = robustness(rows, prof.sim, *prof.robust_sessions, seed=0, progress=True)
        total = round(time.perf_counter() - t0, 1)
    record = {
        "what": __doc__.split("\n\n")[0].replace("\n", " "),
        "profile": prof.name,
        "sessions_per_surface": {"train": prof.robust_sessions[0], "test": prof.robust_sessions[1]},
        "seed": 0,
        "total_s": total,
        "from_run": None if args.existing is None else str(args.existing),
        "rows": out,
    }
    write_result(args.out, record)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
