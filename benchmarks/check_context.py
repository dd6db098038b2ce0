"""The order tracker with and without context on cars of the cabin family, and its rows.

``ordertrack+context``'s settings (``context_s`` 1.5 s, ``context_band_hz`` 60-3000 Hz,
``context_min_s`` 0.5 s) were chosen on car 0 only: training set seed 0, fresh sessions seed
1000 (docs/ordertrack.md). This script reports on cars no setting was chosen on:

1. **Cars** (``--cars``, default 101-103): per car seed N, the default protocol's 50 sessions
   (seed N, car N) to fit each tracker on, and ``--fresh-per-surface`` x 2 fresh sessions of the
   same car (seed N + 1000), scored on windows that do not overlap: MAE against the oracle
   (truth.csv's expected distance) and the nominal-speed table fitted on the same training
   windows, the speed RMSE against truth.csv, the share of windows read with context and the
   share that fell back to the coarse speed; and the car's cabin draws.
2. **Rows** (``--rows``): the reproduction's robustness function (12 + 12 sessions a surface,
   car 0) for the family's extremes and the rates, with each tracker.

Run: ``.venv/bin/python benchmarks/check_context.py [--cars 101 102 103] [--data DIR] [--out JSON]``
(about 4 min a car and 10 min for the rows on 2 quiet cores; with ``--data`` the simulated
sets are kept there and reused). Writes
``benchmarks/results/context_tracker.json`` after every car and row set.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from _provenance import RESULTS, write_result

MODELS = ("ordertrack", "ordertrack+context")
ROWS = (
    "baseline", "real-cabin profile", "Volvo-like cabin", "bright profile",
    "sample rate 1 kHz", "sample rate 500 Hz",
)  # fmt: skip


def _score(model, train, ttr, fresh, tte) -> dict:
    from brakedist.data import gather
    from brakedist.experiments.scoring import references_on
    from brakedist.experiments.speed import speed_rmse_mph

    det = model.predict_details(gather(fresh, tte, model.context_samples))
    y = fresh.labels[tte.session].astype(float)
    refs = references_on(train, ttr, fresh, tte)
    mae = float(np.mean(np.abs(det["distance_ft"] - y)))
    oracle = float(np.mean(np.abs(refs["oracle"] - y)))
    nominal = float(np.mean(np.abs(refs["nominal_speed"] - y)))
    src = det.get("speed_source")
    return {
        "mae_ft": mae,
        "oracle_ft": oracle,
        "nominal_ft": nominal,
        "ratio_to_oracle": mae / oracle,
        "ratio_to_nominal": mae / nominal,
        "speed_rmse_mph": speed_rmse_mph(fresh, tte, det["speed_mps"]),
        "fallback_fraction": float(np.mean(det["fallback"])),
        "context_fraction": float(np.mean(src == "context")) if src is not None else 0.0,
    }


def _true_speed_fit(train, fresh, tte) -> float:
    """MAE ratio to the oracle of ``d = a v + b_surface v^2`` fitted on the training
    sessions' exact speeds (truth.csv) and their labels, applied at the fresh windows' exact
    speeds."""
    from brakedist.experiments.speed import true_speeds
    from brakedist.models.ordertrack.speedsource import distance_fit_shared

    names = sorted(set(train.surfaces.tolist()))
    idx = {s: i for i, s in enumerate(names)}
    v = np.array([train.truth[e.file].speed_mps for e in train.entries])
    g = np.array([idx[s] for s in train.surfaces])
    coef = distance_fit_shared(v, train.labels.astype(float), g, len(names))
    vt, gt = true_speeds(fresh, tte), np.array([idx[s] for s in fresh.surfaces[tte.session]])
    y = fresh.labels[tte.session].astype(float)
    exp = np.array([fresh.truth[e.file].expected_distance_ft for e in fresh.entries])
    pred = coef[gt, 0] * vt + coef[gt, 1] * vt**2
    return float(np.mean(np.abs(pred - y)) / np.mean(np.abs(exp[tte.session] - y)))


def one_car(car: int, tmp: Path, fresh_per_surface: int, cached: bool = False) -> dict:
    """Fit both trackers on car ``car``'s default set, score its fresh sessions (``cached``:
    the sets under ``tmp`` as ``check_context_read.py --data`` keeps them, simulated there
    where missing; 50 fresh sessions a surface, as that script makes them)."""
    from brakedist.data import build_windows, load_dataset
    from brakedist.models.contract import fit_windows
    from brakedist.sim import ProtocolConfig, SimParams, simulate_dataset
    from brakedist.sim.protocol import make_vehicle

    t0 = time.time()
    cfg = ProtocolConfig(seed=car, car_seed=car)
    if cached:
        from check_context_read import data_sets

        train, fresh = data_sets(car, cfg.sample_rate, tmp)
    else:
        sim = SimParams()
        train = load_dataset(simulate_dataset(tmp / f"train{car}", cfg, sim, progress=False))
        fcfg = ProtocolConfig(sessions_per_surface=fresh_per_surface, seed=car + 1000, car_seed=car)
        fresh = load_dataset(simulate_dataset(tmp / f"fresh{car}", fcfg, sim, progress=False))
    length = 6288
    ttr = build_windows(train, range(train.n_sessions), length)
    tte = build_windows(fresh, range(fresh.n_sessions), length, hop=length)
    vehicle = make_vehicle(cfg, SimParams())
    out = {
        "car_seed": car,
        "cabin": {
            "tread_factor": vehicle.tread_factor,
            "low_order_factor": vehicle.rfv_harmonics_n[0] / 30.63,
            "imbalance_kg_m": vehicle.imbalance_kg_m,
        },
        "n_train_sessions": train.n_sessions,
        "n_fresh_sessions": fresh.n_sessions,
        "n_fresh_windows": len(tte),
        "models": {},
    }
    # What a perfect speed reading gives with the distance fitted on these training labels
    # (their trial scatter included): the floor a speed reader cannot go below here.
    out["true_speed_fit_ratio"] = _true_speed_fit(train, fresh, tte)
    for name in MODELS:
        t = time.time()
        model = fit_windows(name, train, ttr)
        out["models"][name] = {**_score(model, train, ttr, fresh, tte), "seconds": time.time() - t}
        print(f"car {car} {name}: {out['models'][name]}", flush=True)
    out["seconds"] = time.time() - t0
    return out


def rows() -> dict:
    """The robustness function's rows for the family's extremes and the rates, per tracker."""
    from brakedist.experiments.profiles import PROFILES
    from brakedist.experiments.robust import ROBUSTNESS, robustness

    chosen = tuple(r for r in ROBUSTNESS if r.name in ROWS)
    sim = PROFILES["default"].sim
    out = {}
    for name in MODELS:
        got = robustness(chosen, sim, 12, 12, seed=0, progress=True, models=(name,))
        out[name] = {"rows": got}
    return out


def _summary(cars: list[dict]) -> dict:
    s = {}
    for name in MODELS:
        r = [c["models"][name]["ratio_to_oracle"] for c in cars]
        v = [c["models"][name]["speed_rmse_mph"] for c in cars]
        s[name] = {
            "mean_ratio_to_oracle": float(np.mean(r)),
            "worst_ratio_to_oracle": float(np.max(r)),
            "mean_speed_rmse_mph": float(np.mean(v)),
        }
    return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cars", type=int, nargs="+", default=[101, 102, 103])
    ap.add_argument("--fresh-per-surface", type=int, default=50)
    ap.add_argument("--no-rows", action="store_true", help="the cars only")
    ap.add_argument("--out", type=Path, default=RESULTS / "context_tracker.json")
    ap.add_argument(
        "--data", type=Path, default=None,
        help="simulated sets cached here (check_context_read.py's; 50 fresh sessions a surface)",
    )  # fmt: skip
    args = ap.parse_args()
    if args.data is not None and args.fresh_per_surface != 50:
        ap.error("--data holds 50 fresh sessions a surface; leave --fresh-per-surface out")
    result = {
        "what": "ordertrack with and without context on cars of the cabin family no setting "
        "was chosen on (settings chosen on car 0: seeds 0 and 1000), and the robustness rows",
        "tuned_on": {"car_seed": 0, "train_seed": 0, "fresh_seed": 1000},
        "cars": [],
    }
    with tempfile.TemporaryDirectory(prefix="brakedist-context-") as tmp:
        root = args.data or Path(tmp)
        for car in args.cars:
            result["cars"].append(
                one_car(car, root, args.fresh_per_surface, cached=args.data is not None)
            )
            result["summary"] = _summary(result["cars"])
            write_result(args.out, result)
    if not args.no_rows:
        result["rows"] = rows()
        write_result(args.out, result)


if __name__ == "__main__":
    main()
