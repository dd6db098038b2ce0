"""Wall time of ``brakedist reproduce`` per profile, stage by stage.

Runs the reproduction (simulating the default data set unless ``--data`` is given) and
writes benchmarks/results/reproduce_<profile>.json with the stage timings that
``reproduce`` records itself, the machine, and whether the profile's goal is met
(default: within 20 minutes on 2 cores; quick: within 2 minutes; paper: no goal on a
CPU, it is meant for a GPU). ``--existing RUN`` reads the timings of a run already made
instead of running again (same measurement, recorded by the run itself).

Run: ``.venv/bin/python benchmarks/bench_reproduce.py --profile default``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

GOALS_S = {"quick": 120.0, "default": 1200.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="quick", choices=("quick", "default", "paper"))
    ap.add_argument("--data", type=Path, default=None, help="data set (default: simulate)")
    ap.add_argument("--existing", type=Path, default=None, help="read timings of this run")
    ap.add_argument("--out", type=Path, default=None, help="JSON to write")
    args = ap.parse_args()

    if args.existing:
        results = json.loads((args.existing / "results.json").read_text())
        wall = results["timings"]["total_s"]
    else:
        from brakedist.experiments.reproduce import reproduce

        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            results = reproduce(args.data, Path(tmp) / "run", args.profile, progress=False)
            wall = time.perf_counter() - t0
    goal = GOALS_S.get(args.profile)
    record = {
        "what": f"brakedist reproduce --profile {args.profile}, wall time by stage",
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    **{k: results["versions"][k] for k in ("torch", "lightning", "numpy")}},
        "profile": args.profile,
        "data_simulated": "simulate_s" in results["timings"],
        "n_sessions": results["dataset"]["n_sessions"],
        "timings_s": {k: round(v, 2) for k, v in results["timings"].items()},
        "total_s": round(wall, 2),
        "total_min": round(wall / 60, 2),
        "goal_s": goal,
        "goal_met": None if goal is None else bool(wall <= goal),
        "headline": results.get("headline", {}),
    }
    out = args.out or Path(__file__).parent / "results" / f"reproduce_{args.profile}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
