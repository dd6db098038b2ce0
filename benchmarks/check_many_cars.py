"""The order tracker on many cars no choice was made on: how often each goal holds.

``ordertrack``'s settings were chosen on car seeds 0, 3, 8 and 30-32
(docs/evaluation.md, "Which data is which"); ``check_fresh_data.py`` reports on car 1. This script
draws more cars (car seeds 11 to 25 by default, no setting chosen on them) and, for each:
simulates the default protocol's 50 sessions (seed N, car seed N), fits one tracker on all
of them (as a user deploying it would; ``reproduce``'s fresh table averages five fold
trackers of 40 sessions instead), once with the shipped settings and once with the settings before
(``BEFORE``: the tracker at 0faa522, whose coarse speed is a ridge regression on band levels and
whose weak matches fall back to it even where the surfaces' templates agree), and scores 100 fresh
sessions of the same car (seed N + 1000), on windows that do not overlap, beside the
nominal-speed table and the oracle fitted on the same training windows.

Per car it records the MAE and its ratios, the speed RMSE against truth.csv, that RMSE's
split into a common scale error and the rest (``speed_scale``), the tracker's own stated
standard error of the scale (``scale_se``), the training sessions' nominal column's
mean log error against truth.csv (what a scale pinned by that column's mean would be off
by), and the speed figures the tracker would give with its scale pinned as before 1e509fe
(``trimmed_mean_pin``: the column's 20 %-trimmed mean instead of ``models.ordertrack.scale``'s
fitted-shape location; the same fit, its fine speeds rescaled by the two pins' ratio).
The summary says on how many cars each goal holds.

Run: ``.venv/bin/python benchmarks/check_many_cars.py [--cars 11 12 ...]
[--train-per-surface 25] [--out JSON]`` (~2.5 min a car on 2 quiet cores). Writes
benchmarks/results/ordertrack_cars_<seeds>.json after every car; a rerun keeps the cars
already there that were made with the same training size and tracker settings.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from _provenance import RESULTS, cars_label, write_result

from brakedist.models.ordertrack.config import OrderTrackConfig

# The tracker at 0faa522: the coarse speed from a ridge regression (not the nearest
# training windows, ``coarse_k``) and no agreement of the surfaces' templates (``agree_tol``).
BEFORE = OrderTrackConfig(agree_tol=0.0, coarse_k=0)
BEFORE_WHAT = "the tracker at 0faa522 (agree_tol=0, coarse_k=0)"


def true_speed_fit(train, fresh, tte, surfaces: list[str]) -> float:
    """MAE of the tracker's distance fit (``d = a v + b_surface v^2``, one lag) made on the
    training sessions' exact speeds and applied at the fresh windows' exact speeds: what a
    perfect speed reading gives with the distance fitted on these sessions' labels (their
    trial scatter included); the oracle knows the car's physics instead (truth.csv)."""
    from brakedist.experiments.speed import true_speeds
    from brakedist.models.ordertrack.speedsource import distance_fit_shared

    idx = {s: i for i, s in enumerate(surfaces)}
    v = np.array([train.truth[e.file].speed_mps for e in train.entries])
    g = np.array([idx[s] for s in train.surfaces])
    coef = distance_fit_shared(v, train.labels.astype(float), g, len(surfaces))
    vt, gt = true_speeds(fresh, tte), np.array([idx[s] for s in fresh.surfaces[tte.session]])
    pred = coef[gt, 0] * vt + coef[gt, 1] * vt**2
    return float(np.mean(np.abs(pred - fresh.labels[tte.session])))


def one_car(car: int, tmp: Path, train_per_surface: int = 25) -> dict:
    """Train on car ``car``'s default set (or a smaller one), score its 100 fresh sessions."""
    from brakedist.data import build_windows, gather, load_dataset
    from brakedist.experiments.scoring import references_on
    from brakedist.experiments.speed import speed_rmse_mph, speed_scale
    from brakedist.models.contract import fit_windows
    from brakedist.models.ordertrack.vehicle_check import apply_vehicle_check
    from brakedist.sim import ProtocolConfig, simulate_dataset
    from brakedist.units import MPH

    t0 = time.time()
    train = load_dataset(
        simulate_dataset(
            tmp / "train",
            ProtocolConfig(seed=car, car_seed=car, sessions_per_surface=train_per_surface),
            progress=False,
        ),
        progress=False,
    )
    cfg = ProtocolConfig(seed=car + 1000, car_seed=car, sessions_per_surface=50)
    fresh = load_dataset(simulate_dataset(tmp / "fresh", cfg, progress=False), progress=False)
    ttr = build_windows(train, range(train.n_sessions), 6288)
    tte = build_windows(fresh, range(fresh.n_sessions), 6288, hop=6288)
    tracker = fit_windows("ordertrack", train, ttr)
    xf = gather(fresh, tte)
    # The fresh set is one vehicle's windows: the vehicle check judges them all (on a
    # clean car it should not fire; where it does, every window is on the coarse speed).
    det, verdict = apply_vehicle_check(tracker.predict_details(xf), tracker.config)
    y = fresh.labels[tte.session].astype(float)
    refs = references_on(train, ttr, fresh, tte)
    mae = {
        "ordertrack": float(np.mean(np.abs(det["distance_ft"] - y))),
        "nominal_speed": float(np.mean(np.abs(refs["nominal_speed"] - y))),
        "oracle": float(np.mean(np.abs(refs["oracle"] - y))),
        "true_speed_fit": true_speed_fit(train, fresh, tte, tracker.surfaces),
    }
    # The same tracker with the settings before, side by side: what the change made.
    before = fit_windows("ordertrack", train, ttr, config=BEFORE)
    det0 = before.predict_details(xf)
    mae0 = float(np.mean(np.abs(det0["distance_ft"] - y)))
    before_rec = {
        "use_coarse": dict(zip(before.surfaces, before.state.use_coarse.tolist(), strict=True)),
        "mae_ft": round(mae0, 3),
        "ratio_to_oracle": round(mae0 / mae["oracle"], 3),
        "speed_rmse_mph": round(speed_rmse_mph(fresh, tte, det0["speed_mps"]), 3),
    }
    # The training sessions' nominal column against their true speeds: its mean log error
    # is what pins the tracker's common scale.
    v_true = np.array([train.truth[e.file].speed_mps for e in train.entries])
    v_nom = np.array([e.speed_mph for e in train.entries]) * MPH
    nominal_mean_err = float(100 * np.mean(np.log(v_nom / v_true)))
    # None where every window is on the coarse speed (the vehicle check fired): NaN.
    split = speed_scale(fresh, tte, det["speed_mps"], ~det["fallback"]) or {
        "speed_scale_error_pct": float("nan"),
        "speed_rmse_rescaled_mph": float("nan"),
    }
    se = tracker.scale_se
    # The same tracker's speeds with the scale pinned as before (the trimmed mean): the
    # fine speeds carry the pin's factor, the coarse ones were fitted on it (kept as is).
    sf = tracker.fit_report.scale_fit
    back = np.where(det["fallback"], 1.0, np.exp(sf["trimmed_log_factor"] - sf["log_factor"]))
    split0 = speed_scale(fresh, tte, det["speed_mps"] * back, ~det["fallback"]) or split
    return {
        "car_seed": car,
        "fresh_seed": car + 1000,
        "train_sessions": train.n_sessions,
        "fresh_sessions": fresh.n_sessions,
        "fresh_windows": len(tte),
        "mae_ft": {k: round(v, 3) for k, v in mae.items()},
        "ratio_to_oracle": round(mae["ordertrack"] / mae["oracle"], 3),
        "ratio_to_nominal_table": round(mae["ordertrack"] / mae["nominal_speed"], 3),
        "true_speed_fit_to_oracle": round(mae["true_speed_fit"] / mae["oracle"], 3),
        "speed_rmse_mph": round(speed_rmse_mph(fresh, tte, det["speed_mps"]), 3),
        "speed_scale_error_pct": round(split["speed_scale_error_pct"], 3),
        "speed_rmse_rescaled_mph": round(split["speed_rmse_rescaled_mph"], 3),
        "stated_scale_se_pct": round(100 * se, 3) if se is not None else None,
        "nominal_column_mean_error_pct": round(nominal_mean_err, 3),
        "scale_pin": {"beta": sf["beta"], "left_out": sf["left_out"]},
        "trimmed_mean_pin": {
            "speed_rmse_mph": round(speed_rmse_mph(fresh, tte, det["speed_mps"] * back), 3),
            "speed_scale_error_pct": round(split0["speed_scale_error_pct"], 3),
        },
        "fallback_share": round(float(np.mean(det["fallback"])), 3),
        "vehicle_check": verdict,
        "use_coarse": dict(zip(tracker.surfaces, tracker.state.use_coarse.tolist(), strict=True)),
        "before": before_rec,
        "seconds": round(time.time() - t0, 1),
    }


def summary(cars: list[dict]) -> dict:
    """How many cars meet each goal, and whether the scale error is the nominal column's."""
    rmse = np.array([c["speed_rmse_mph"] for c in cars])
    ratio = np.array([c["ratio_to_oracle"] for c in cars])
    table = np.array([c["ratio_to_nominal_table"] for c in cars])
    scale = np.array([c["speed_scale_error_pct"] for c in cars])
    nominal = np.array([c["nominal_column_mean_error_pct"] for c in cars])
    se = np.array([c["stated_scale_se_pct"] for c in cars], float)
    rest = np.array([c["speed_rmse_rescaled_mph"] for c in cars])
    old_pin = [c.get("trimmed_mean_pin", {}) for c in cars]  # absent in older records
    rmse0 = np.array([p.get("speed_rmse_mph", np.nan) for p in old_pin], float)
    scale0 = np.array([p.get("speed_scale_error_pct", np.nan) for p in old_pin], float)
    out = {
        "cars": len(cars),
        "ratio_to_oracle": {"mean": float(ratio.mean()), "max": float(ratio.max())},
        "cars_at_most_1.15x_oracle": int(np.sum(ratio <= 1.15)),
        # exact speeds, distance fitted on the same training sessions (absent from files
        # written before 2edd880)
        "true_speed_fit_to_oracle_mean": float(
            np.mean([c.get("true_speed_fit_to_oracle", np.nan) for c in cars])
        ),
        "cars_at_least_25pct_below_table": int(np.sum(table <= 0.75)),
        "speed_rmse_mph": {"mean": float(rmse.mean()), "max": float(rmse.max())},
        "cars_speed_rmse_at_most_0.3": int(np.sum(rmse <= 0.3)),
        "speed_rmse_rescaled_mph": {"mean": float(rest.mean()), "max": float(rest.max())},
        # Both as 100 x a mean log ratio (estimate / truth; nominal / truth): a column that
        # reads x % high pins the tracker's scale x % high, so the two should agree.
        "scale_error_vs_nominal_column": {
            "correlation": float(np.corrcoef(scale, nominal)[0, 1]) if len(cars) > 2 else None,
            "mean_abs_difference_pct": float(np.mean(np.abs(scale - nominal))),
        },
        "before": {
            "what": BEFORE_WHAT,
            "ratio_to_oracle_mean": float(np.mean([c["before"]["ratio_to_oracle"] for c in cars])),
            "cars_at_most_1.15x_oracle": int(
                sum(c["before"]["ratio_to_oracle"] <= 1.15 for c in cars)
            ),
            "speed_rmse_mph_mean": float(np.mean([c["before"]["speed_rmse_mph"] for c in cars])),
            "cars_speed_rmse_at_most_0.3": int(
                sum(c["before"]["speed_rmse_mph"] <= 0.3 for c in cars)
            ),
            "cars_better_now": int(
                sum(c["mae_ft"]["ordertrack"] < c["before"]["mae_ft"] for c in cars)
            ),
        },
        "trimmed_mean_pin": {
            "speed_rmse_mph_mean": float(np.mean(rmse0)),
            "cars_speed_rmse_at_most_0.3": int(np.sum(rmse0 <= 0.3)),
            "scale_error_rms_pct": float(np.sqrt(np.mean(scale0**2))),
        },
        "scale_error_rms_pct": float(np.sqrt(np.mean(scale**2))),
        "scale_error_in_stated_se": {
            "rms_z": float(np.sqrt(np.mean((scale / se) ** 2))),
            "max_abs_z": float(np.max(np.abs(scale / se))),
        },
    }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cars", type=int, nargs="+", default=list(range(11, 26)), help="car seeds")
    ap.add_argument(
        "--train-per-surface",
        type=int,
        default=25,
        help="training sessions per surface (25: the default set; reproduce's fold trackers "
        "see 20, its robustness rows 12)",
    )
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help="JSON to write (default results/ordertrack_cars_<seeds>.json)",
    )
    args = ap.parse_args()
    if args.out is None:
        args.out = RESULTS / f"ordertrack_cars_{cars_label(args.cars)}.json"

    record = {
        "what": __doc__.split("\n")[0],
        "train_sessions_per_surface": args.train_per_surface,
        # A rerun keeps the cars already there only if they were made with these settings.
        "tracker_config": json.loads(json.dumps(asdict(OrderTrackConfig()))),
        "cars": [],
    }
    # Resumable: cars already in --out (same training size) are kept, not run again; the
    # file is rewritten after every car, so a stopped run loses one car at most.
    try:
        old = json.loads(args.out.read_text())
        same = old.get("tracker_config") == record["tracker_config"]
        if old.get("train_sessions_per_surface") == args.train_per_surface and same:
            record["cars"] = [c for c in old["cars"] if c["car_seed"] in args.cars]
            record["notes"] = old.get("notes", [])  # how the kept cars were obtained
    except (OSError, ValueError, KeyError):
        pass
    done = {c["car_seed"] for c in record["cars"]}
    for car in args.cars:
        if car in done:
            continue
        # Each car in a temporary folder of its own, with a private session cache: these
        # throw-away sets (~2.5 GB a car) must neither fill the disk nor the user's cache.
        with tempfile.TemporaryDirectory() as tmp:
            os.environ["BRAKEDIST_CACHE"] = str(Path(tmp) / "cache")
            record["cars"].append(one_car(car, Path(tmp) / "work", args.train_per_surface))
        print(json.dumps(record["cars"][-1]), flush=True)
        record["cars"].sort(key=lambda c: args.cars.index(c["car_seed"]))
        record["summary"] = summary(record["cars"])
        record["total_s"] = round(sum(c["seconds"] for c in record["cars"]), 1)
        write_result(args.out, record)  # atomic
    print(json.dumps(record.get("summary"), indent=1))


if __name__ == "__main__":
    main()
