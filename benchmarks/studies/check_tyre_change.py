"""Another tyre at test time: where the order tracker's error sits, surface by surface.

The robustness table's other-tyre rows (60 or 75 pitches instead of 67, a 0.34 m rolling
radius instead of 0.323) are above or near the nominal-speed table. This script takes them
apart. Per car (default: the tuning cars 0, 3 and 8) it fits one tracker on the default
protocol's 50 sessions of the trained tyre (seed N, car seed N), then scores, on windows that
do not overlap, 30 fresh sessions of the same car (seed N + 1000) with the trained tyre and 30
(seed N + 2000) with each other tyre. Per surface it records the share of windows flagged
``ood``, the median log error of the fine speed on the *unflagged* windows against truth.csv,
the order of the tones that moved (``log(pitches / 67)``, ``log(0.323 / r)``), and the MAE
of the tracker, of its coarse speed alone, and of the nominal-speed table.

What it shows (README "Where it breaks"): on asphalt every rolling tone in the correlation
band is the tyre's own (tread pitches, wheel orders), so another tyre is read as a speed
change of exactly the tones' ratio, with a match as strong as the trained tyre's: few
windows are flagged and nothing in the window tells the two apart. On concrete the road's
own lines (tining, joints: fixed in road distance) disagree with the moved tyre tones:
most windows are flagged and fall back, and the unflagged ones read the right speed.

Per tyre it also records the vehicle check
(:mod:`brakedist.models.ordertrack.vehicle_check`) over both
surfaces' windows, one vehicle's, and the MAE with it applied beside the table's: where the
check says refit, every window falls back to the coarse speed.

Run: ``.venv/bin/python benchmarks/studies/check_tyre_change.py [--cars 0 3 8] [--out JSON]``
(about 3 min a car on 2 cores; writes benchmarks/studies/results/tyre_change_cars_<cars>.json).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _provenance
from _provenance import STUDY_RESULTS, cars_label, write_result  # noqa: E402

TRAINED_PITCHES, TRAINED_RADIUS_M = 67, 0.323
TYRES = {
    "trained tyre": ("", 0.0),
    "60 pitches": ("[tire]\npitches = 60\n", float(np.log(60 / TRAINED_PITCHES))),
    "75 pitches": ("[tire]\npitches = 75\n", float(np.log(75 / TRAINED_PITCHES))),
    "radius 0.34 m": ("[tire]\nrolling_radius_m = 0.34\n", float(np.log(TRAINED_RADIUS_M / 0.34))),
}


def train_set(car: int, tmp: Path):
    """Car ``car``'s default set (seed N, car seed N, 50 sessions), simulated under ``tmp``."""
    from brakedist.data import load_dataset
    from brakedist.sim import ProtocolConfig, simulate_dataset

    return load_dataset(
        simulate_dataset(tmp / "train", ProtocolConfig(seed=car, car_seed=car), progress=False),
        progress=False,
    )


def tyre_sets(car: int, tmp: Path, per_surface: int):
    """Per tyre of :data:`TYRES`: ``(name, tones moved, fresh sessions of the car on it)``
    (seed N + 1000 on the trained tyre, N + 2000 on the others)."""
    from brakedist.data import load_dataset
    from brakedist.sim import ProtocolConfig, load_params, simulate_dataset

    for i, (tyre, (toml, moved)) in enumerate(TYRES.items()):
        (tmp / f"t{i}.toml").write_text(toml)
        cfg = ProtocolConfig(
            seed=car + (1000 if not toml else 2000), car_seed=car, sessions_per_surface=per_surface
        )
        params = load_params(tmp / f"t{i}.toml")
        yield (
            tyre,
            moved,
            load_dataset(
                simulate_dataset(tmp / f"test{i}", cfg, params, progress=False), progress=False
            ),
        )


def one_car(car: int, tmp: Path, per_surface: int = 15) -> dict:
    """Fit on car ``car``'s default set; per tyre and surface, where the error sits."""
    from brakedist.data import build_windows, gather
    from brakedist.experiments.scoring import references_on
    from brakedist.experiments.speed import true_speeds
    from brakedist.models.contract import fit_windows
    from brakedist.models.ordertrack.vehicle_check import apply_vehicle_check

    train = train_set(car, tmp)
    ttr = build_windows(train, range(train.n_sessions), 6288)
    tracker = fit_windows("ordertrack", train, ttr)
    out = {}
    for tyre, moved, test in tyre_sets(car, tmp, per_surface):
        tte = build_windows(test, range(test.n_sessions), 6288, hop=6288)
        det = tracker.predict_details(gather(test, tte))
        y = test.labels[tte.session].astype(float)
        refs = references_on(train, ttr, test, tte)
        lr = np.log(det["speed_mps"] / true_speeds(test, tte))
        surf = test.surfaces[tte.session]
        checked, verdict = apply_vehicle_check(det, tracker.config)
        verdict["mae_ft"] = {
            "checked": round(float(np.mean(np.abs(checked["distance_ft"] - y))), 3),
            "per_window": round(float(np.mean(np.abs(det["distance_ft"] - y))), 3),
            "nominal_speed": round(float(np.mean(np.abs(refs["nominal_speed"] - y))), 3),
            "oracle": round(float(np.mean(np.abs(refs["oracle"] - y))), 3),
        }
        rows = {}
        for sf in np.unique(surf):
            m = surf == sf
            fine = m & ~det["ood"]
            rows[str(sf)] = {
                "windows": int(m.sum()),
                "ood_share": round(float(det["ood"][m].mean()), 3),
                "unflagged_speed_error_pct": (
                    round(float(100 * np.median(lr[fine])), 2) if fine.any() else None
                ),
                "mae_ft": {
                    "ordertrack": round(float(np.mean(np.abs(det["distance_ft"][m] - y[m]))), 3),
                    "coarse_only": round(
                        float(np.mean(np.abs(det["coarse_distance_ft"][m] - y[m]))), 3
                    ),
                    "nominal_speed": round(
                        float(np.mean(np.abs(refs["nominal_speed"][m] - y[m]))), 3
                    ),
                    "oracle": round(float(np.mean(np.abs(refs["oracle"][m] - y[m]))), 3),
                },
            }
        out[tyre] = {
            "tones_moved_pct": round(100 * moved, 2),
            "surfaces": rows,
            "vehicle_check": verdict,
        }
    return {"car_seed": car, "train_sessions": train.n_sessions, "tyres": out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cars", type=int, nargs="+", default=[0, 3, 8])
    ap.add_argument("--per-surface", type=int, default=15, help="test sessions per surface")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    cars = []
    for car in args.cars:
        with tempfile.TemporaryDirectory(prefix="brakedist-tyre-") as tmp:
            cars.append(one_car(car, Path(tmp), args.per_surface))
        for tyre, rec in cars[-1]["tyres"].items():
            s = rec["surfaces"]
            print(
                f"car {car} {tyre:14s} "
                + " | ".join(
                    f"{sf}: ood {r['ood_share']:.2f}, unflagged speed "
                    f"{r['unflagged_speed_error_pct']}% (tones {rec['tones_moved_pct']:+.1f}%), "
                    f"MAE {r['mae_ft']['ordertrack']:.2f} "
                    f"vs table {r['mae_ft']['nominal_speed']:.2f}"
                    for sf, r in s.items()
                ),
                flush=True,
            )
            v = rec["vehicle_check"]
            print(
                f"    vehicle check: ood {v['ood_share']:.2f} over {v['windows']} windows, "
                f"refit {v['refit']}; MAE checked {v['mae_ft']['checked']:.2f} / per window "
                f"{v['mae_ft']['per_window']:.2f} vs table {v['mae_ft']['nominal_speed']:.2f}",
                flush=True,
            )
    rec = {
        "what": "per surface: ood share, the unflagged windows' speed error, MAE; per tyre: "
        "the vehicle check over both surfaces and the MAE with it; "
        "trained on the tyre of 67 pitches and 0.323 m, tested on others",
        "command": "benchmarks/studies/check_tyre_change.py --cars "
        + " ".join(map(str, args.cars))
        + f" --per-surface {args.per_surface}",
        "cars": cars,
    }
    name = f"tyre_change_cars_{cars_label(args.cars)}.json"
    write_result(args.out or STUDY_RESULTS / name, rec)


if __name__ == "__main__":
    main()
