"""The order tracker on data sets no choice was made on: other seeds, other cars.

``ordertrack``'s settings were chosen on the default data set (seed 0) and one fresh set of
its car (seed 7, car seed 0). This script runs, for each ``--seeds`` value N, a reproduction
on a new data set (seed N, car seed N: another car and other sessions) whose fold models are
scored on 100 fresh sessions of that car (seed N + 1000), beside the nominal-speed table,
the oracle and aeon's MiniRocket; and one set at speeds never trained on (17 and 23 mph,
car seed N). No CNN rows: they are the default profile's business. Writes
benchmarks/results/fresh_car_<seeds>.json.

Run: ``.venv/bin/python benchmarks/check_fresh_data.py [--seeds 1 2] [--speed-channel]``
(~6 min a seed on 2 cores). ``--speed-channel``: the sets carry a CAN speed channel, so the
fresh rows gain ``measured_speed`` (a speed sensor alone) and ``ordertrack+speed`` (the
tracker fused with it); written to ``fresh_car_<seeds>_speed_channel.json``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from _provenance import RESULTS, write_result


def _unseen_speeds(seed: int, tmp: Path) -> dict:
    """Train on the seed's 15/20/25 mph set, score a 17/23 mph set of the same car."""
    from brakedist.data import build_windows, gather, load_dataset
    from brakedist.experiments.scoring import references_on
    from brakedist.experiments.speed import speed_rmse_mph, speed_scale
    from brakedist.models.contract import fit_windows
    from brakedist.models.ordertrack.vehicle_check import apply_vehicle_check
    from brakedist.sim import ProtocolConfig, simulate_dataset

    train = load_dataset(
        simulate_dataset(tmp / "u_train", ProtocolConfig(seed=seed), progress=False)
    )
    cfg = ProtocolConfig(seed=seed + 2000, car_seed=seed, speeds_mph=(17.0, 23.0))
    test = load_dataset(simulate_dataset(tmp / "u_test", cfg, progress=False))
    ttr = build_windows(train, range(train.n_sessions), 6288)
    tte = build_windows(test, range(test.n_sessions), 6288)
    tracker = fit_windows("ordertrack", train, ttr)
    # Speeds between the trained classes must not look like another vehicle.
    det, verdict = apply_vehicle_check(tracker.predict_details(gather(test, tte)), tracker.config)
    y = test.labels[tte.session]
    refs = references_on(train, ttr, test, tte)
    mae = float(np.mean(np.abs(det["distance_ft"] - y)))
    oracle = float(np.mean(np.abs(refs["oracle"] - y)))
    return {
        "speeds_mph": [17.0, 23.0],
        "n_sessions": test.n_sessions,
        "ordertrack_mae_ft": round(mae, 3),
        "oracle_mae_ft": round(oracle, 3),
        "ratio_to_oracle": round(mae / oracle, 3),
        "speed_rmse_mph": round(speed_rmse_mph(test, tte, det["speed_mps"]), 3),
        **{
            k: round(v, 3)
            for k, v in (speed_scale(test, tte, det["speed_mps"], ~det["fallback"]) or {}).items()
        },
        "vehicle_check": verdict,
        "note": "the nominal-speed table has no 17 or 23 mph class, so it has no row here",
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2], help="data set seeds")
    ap.add_argument(
        "--speed-channel",
        action="store_true",
        help="simulate the sets with a CAN speed channel (simulate --speed-channel): the "
        "fresh rows gain measured_speed and ordertrack+speed",
    )
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help="JSON to write (default: "
        "results/fresh_car_<seeds>.json, or fresh_car_<seeds>_speed_channel.json)",
    )
    args = ap.parse_args()
    if args.out is None:
        seeds = "_".join(map(str, args.seeds))
        name = f"fresh_car_{seeds}{'_speed_channel' if args.speed_channel else ''}.json"
        args.out = RESULTS / name

    from brakedist.experiments import profiles as P
    from brakedist.experiments import reproduce as R

    base = P.get_profile("default")
    P.PROFILES["fresh"] = replace(
        base,
        name="fresh",
        sweep_lengths=(6288,),
        paper_folds=(0,),
        models=(),
        robust_rows=(),
        note="fresh-data check: ordertrack, the peer and the references only",
    )
    record = {"what": __doc__.split("\n")[0], "runs": []}
    for seed in args.seeds:
        with tempfile.TemporaryDirectory() as tmp:
            from brakedist.sim import ProtocolConfig, simulate_dataset

            cfg = ProtocolConfig(seed=seed, car_seed=seed, speed_channel=args.speed_channel)
            data = simulate_dataset(Path(tmp) / "data", cfg, progress=False)
            res = R.reproduce(
                data, Path(tmp) / "run", "fresh", seed=seed, progress=False, report=False
            ).to_dict()
            unseen = _unseen_speeds(seed, Path(tmp))
        fresh = {
            r["model"]: {
                k: (round(v, 3) if isinstance(v, float) else v)
                for k, v in r.items()
                if k != "model"
            }
            for r in res["fresh"]["rows"]
        }
        folds = {f"{r['protocol']}/{r['model']}": round(r["mae_ft_mean"], 3) for r in res["rows"]}
        record["runs"].append(
            {
                "seed": seed,
                "car_seed": seed,
                "speed_channel": args.speed_channel,
                "fresh_seed": res["fresh"]["seed"],
                "fresh_sessions": res["fresh"]["n_sessions"],
                "fresh": fresh,
                "five_fold_mae_ft": folds,
                "unseen_speeds": unseen,
                "total_s": round(res["timings"]["total_s"], 1),
            }
        )
        print(json.dumps(record["runs"][-1], indent=1), flush=True)
    write_result(args.out, record)


if __name__ == "__main__":
    main()
