"""The vehicle check on a stream: does ``brakedist stream`` say refit after another tyre, and
only then?

Per car (default: 49, 50, 51, on which no choice of the stream's gates was made; the gates
were set on whole-session streams of cars 0 and 3) it fits one tracker on the default
protocol's 50 sessions (seed N, car seed N) and saves it as ``model.npz``; then, per tyre
(the trained one and ``check_tyre_change.TYRES``' three others), it simulates fresh sessions
of the car, shuffles them into one drive (asphalt and concrete mixed), and streams every row
of every session CSV (run-up, the constant-speed span, the brake, the stop; the clock
restarting at each session is a ``clock_step`` line) through :class:`Streamer`, as ``brakedist
stream model.npz`` does. Recorded per tyre: the verdict at the end, the share of lines that
said refit once a verdict was reached and the first line to say it, the steady hops' ``ood``
share, and the MAE of the lines whose window lies in a constant-speed span (what the model
is made for) with the check and without it (``--no-vehicle-check``), beside the offline
check's figures on the same sessions (``check_dataset``).

Run: ``.venv/bin/python benchmarks/studies/check_stream_vehicle.py [--cars 49 50 51] [--out JSON]``
(about 5 min a car on 2 cores; writes benchmarks/studies/results/stream_vehicle_cars_<seeds>.json).
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from check_tyre_change import train_set, tyre_sets

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _provenance
from _provenance import STUDY_RESULTS, cars_label, write_result  # noqa: E402

PER_SURFACE = 8


def drive(ds, order: np.ndarray) -> tuple[list[bytes], list[tuple[int, int, int, float]]]:
    """One stream of the sessions in ``order``: its lines, and per session (first data row
    of the stream, valid start, valid stop, label) in stream rows (1-based, as lines say)."""
    from brakedist.data.layout import SESSIONS_DIR

    lines, spans, row = [b"time_s,ax_g,ay_g,az_g\n"], [], 1
    for i in order.tolist():
        e = ds.entries[i]
        body = (Path(ds.root) / SESSIONS_DIR / e.file).read_bytes().splitlines(keepends=True)[1:]
        spans.append((row, row + e.valid_start, row + e.valid_stop, float(ds.labels[i])))
        lines += body
        row += len(body)
    return lines, spans


def stream_once(model: Path, lines: list[bytes], check: bool) -> list[dict]:
    """Every JSON line ``brakedist stream model.npz`` writes for ``lines``."""
    from brakedist.deploy.runtime import load_predictor
    from brakedist.deploy.stream import Streamer, run_stream

    out = io.StringIO()
    run_stream(Streamer(load_predictor(model), vehicle_check=check), lines, out)
    return [json.loads(ln) for ln in out.getvalue().splitlines()]


def score(recs: list[dict], spans, L: int) -> dict:
    """MAE of the lines whose window ends inside a constant-speed span (its start too)."""
    err = []
    for r in recs:
        if r["estimate_ft"] is None:
            continue
        end = r["row"]
        for _first, v0, v1, label in spans:
            if v0 <= end - L + 1 and end < v1:
                err.append(abs(r["estimate_ft"] - label))
                break
    return {"lines": len(err), "mae_ft": round(float(np.mean(err)), 3) if err else None}


def one_car(car: int, tmp: Path, per_surface: int) -> dict:
    from brakedist.data import build_windows
    from brakedist.models.contract import fit_windows
    from brakedist.models.ordertrack.vehicle_check import check_dataset

    train = train_set(car, tmp)
    tracker = fit_windows("ordertrack", train, build_windows(train, range(train.n_sessions), 6288))
    model = tmp / "model.npz"
    tracker.save(model)
    L = 6288
    out = {}
    for tyre, _moved, test in tyre_sets(car, tmp, per_surface):
        order = np.random.default_rng(car).permutation(test.n_sessions)
        lines, spans = drive(test, order)
        recs = stream_once(model, lines, check=True)
        plain = stream_once(model, lines, check=False)
        verdicts = [r["vehicle"] for r in recs if "vehicle" in r]
        judged = [v["refit"] for v in verdicts if v["refit"] is not None]
        first = next((k for k, v in enumerate(verdicts) if v["refit"]), None)
        out[tyre] = {
            "lines": len(recs),
            "final": verdicts[-1],
            "judged_lines": len(judged),
            "refit_share_of_judged": round(float(np.mean(judged)), 3) if judged else None,
            "first_refit_line": first,
            "mae_constant_speed": {
                "checked": score(recs, spans, L),
                "unchecked": score(plain, spans, L),
            },
            "offline_check": check_dataset(tracker, test),
        }
    return {"car_seed": car, "sessions_per_tyre": 2 * per_surface, "tyres": out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cars", type=int, nargs="+", default=[49, 50, 51])
    ap.add_argument("--per-surface", type=int, default=PER_SURFACE, help="sessions a surface")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    cars = []
    for car in args.cars:
        with tempfile.TemporaryDirectory(prefix="brakedist-svc-") as tmp:
            cars.append(one_car(car, Path(tmp), args.per_surface))
        for tyre, r in cars[-1]["tyres"].items():
            f, m = r["final"], r["mae_constant_speed"]
            print(
                f"car {car} {tyre:14s} steady hops {f['hops']} ood {f['ood_share']}, refit "
                f"{f['refit']} (of judged lines {r['refit_share_of_judged']}, first at line "
                f"{r['first_refit_line']} of {r['lines']}); offline "
                f"{r['offline_check']['ood_share']:.3f} refit {r['offline_check']['refit']}; MAE "
                f"checked {m['checked']['mae_ft']} / unchecked {m['unchecked']['mae_ft']}",
                flush=True,
            )
    rec = {
        "what": "brakedist stream model.npz over whole simulated sessions, shuffled into one "
        "drive per tyre: the vehicle check's verdict line by line, and the MAE of the lines "
        "inside constant-speed spans with and without it; trained on 67 pitches, 0.323 m",
        "command": "benchmarks/studies/check_stream_vehicle.py --cars "
        + " ".join(map(str, args.cars))
        + f" --per-surface {args.per_surface}",
        "cars": cars,
    }
    out = args.out or STUDY_RESULTS / f"stream_vehicle_cars_{cars_label(args.cars)}.json"
    write_result(out, rec)


if __name__ == "__main__":
    main()
