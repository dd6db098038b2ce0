"""Our models on a data set no choice was made on: a guard against selection on test folds.

The spectral settings of ``specnet``/``physnet`` were chosen by their 5-fold session-protocol
error on the default data set (seed 0). This script simulates a fresh data set (another
seed: other sessions, other exact speeds, other trials), runs the default profile's rows of
ours plus the reference rows on it, and writes benchmarks/results/fresh_data_check.json.

Run: ``.venv/bin/python benchmarks/check_fresh_data.py [--seed 1]`` (~8 min on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import replace
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=1, help="seed of the fresh data set")
    ap.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "fresh_data_check.json"
    )
    args = ap.parse_args()

    from brakedist.experiments import reproduce as R

    base = R.get_profile("default")
    R.PROFILES["fresh"] = replace(
        base,
        name="fresh",
        sweep_lengths=(6288,),
        paper_folds=(0,),
        models=tuple(m for m in base.models if m.kind == "ours"),
        note="fresh-data check: our rows and the references only",
    )
    with tempfile.TemporaryDirectory() as tmp:
        res = R.reproduce(
            None, Path(tmp) / "run", "fresh", seed=args.seed, progress=False, report=False
        )
    rows = {
        f"{r['protocol']}/{r['model']}": {
            "mae_ft_mean": round(r["mae_ft_mean"], 3),
            "mae_ft_std": round(r["mae_ft_std"], 3),
            "folds": [round(f["mae_ft"], 3) for f in r["folds"]],
        }
        for r in res["rows"]
    }
    record = {
        "what": __doc__.split("\n")[0],
        "seed": args.seed,
        "rows": rows,
        "headline": res["headline"],
        "total_s": round(res["timings"]["total_s"], 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
