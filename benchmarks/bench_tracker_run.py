"""The order tracker on the user's path: `train --model ordertrack` timed, and checked honestly.

Three measurements, each through the real command line (subprocesses of `brakedist`):

1. **Fit cost**: `brakedist train DATA --model ordertrack` on the default 50-session data
   set, its fit time (metrics.json ``train_seconds``), the whole command's wall time and
   peak memory, beside one epoch of a network on the same split (`--model specnet
   --epochs 1`, the default preset's batch).
2. **Held out**: a car no setting was ever chosen on (``--car-seed``, default 4242): a
   50-session training set and 100 fresh sessions of the same car; `train` then `evaluate
   RUN --data FRESH`; the tracker's MAE and its ratio to the oracle on the same windows, the
   nominal-speed table's, and the speed read-out's RMSE.
3. **The quick start**: the README's commands exactly as printed, timed one by one.

Run: ``.venv/bin/python benchmarks/bench_tracker_run.py [--car-seed N] [--skip-quickstart]``
(about 6-8 min on 2 quiet cores); writes ``benchmarks/results/tracker_run.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))
from _provenance import write_result  # noqa: E402

OUT = HERE / "results" / "tracker_run.json"
BD = str(Path(sys.executable).with_name("brakedist"))


#: Runs argv as a child and prints the child's own peak RSS (KiB) last on stderr: each
#: measured command gets a fresh parent, so no other child's peak is mixed in.
_WRAP = (
    "import resource, subprocess, sys\n"
    "rc = subprocess.run(sys.argv[1:]).returncode\n"
    "print(f'MAXRSS_KIB={resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}', "
    "file=sys.stderr)\n"
    "sys.exit(rc)\n"
)


def run(cmd: list[str] | str, cwd: Path, env: dict) -> dict:
    """One command as a child process: its wall time, its own peak RSS and its output."""
    argv = ["bash", "-o", "pipefail", "-c", cmd] if isinstance(cmd, str) else cmd
    t0 = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-c", _WRAP, *argv], cwd=cwd, env=env, capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"{cmd} failed ({res.returncode}): {res.stderr[-800:]}")
    peak = int(res.stderr.rsplit("MAXRSS_KIB=", 1)[1].split()[0])
    return {"wall_s": round(wall, 2), "peak_rss_mib": round(peak / 1024, 1), "stdout": res.stdout}


def fit_cost(work: Path, env: dict) -> dict:
    data = work / "default"
    run([BD, "simulate", str(data), "--seed", "0", "--quiet"], work, env)
    out = {}
    for name, extra in (("ordertrack", []), ("specnet_one_epoch", ["--epochs", "1"])):
        model = "ordertrack" if name == "ordertrack" else "specnet"
        r = run(
            [BD, "train", str(data), "--model", model, *extra, "--quiet", "--json",
             "--out", str(work / f"run_{name}")],
            work, env,
        )  # fmt: skip
        m = json.loads(r["stdout"])
        out[name] = {
            "train_seconds": round(float(m["train_seconds"]), 2),
            "command_wall_s": r["wall_s"],
            "command_peak_rss_mib": r["peak_rss_mib"],
            "test_mae_ft": round(float(m["mae_ft"]), 3),
            "n_train_windows": m["n_train_windows"],
        }
    return out


def held_out(work: Path, env: dict, car: int) -> dict:
    train, fresh, rundir = work / f"car{car}", work / f"car{car}_fresh", work / f"run_car{car}"
    run([BD, "simulate", str(train), "--seed", str(car), "--car-seed", str(car), "--quiet"],
        work, env)  # fmt: skip
    run([BD, "simulate", str(fresh), "--seed", str(car + 1), "--car-seed", str(car),
         "--sessions-per-surface", "50", "--quiet"], work, env)  # fmt: skip
    t = json.loads(run([BD, "train", str(train), "--out", str(rundir), "--quiet", "--json"],
                       work, env)["stdout"])  # fmt: skip
    e = json.loads(run([BD, "evaluate", str(rundir), "--data", str(fresh), "--quiet", "--json"],
                       work, env)["stdout"])  # fmt: skip
    refs = e["references"]
    return {
        "car_seed": car,
        "train_sessions": 50,
        "fresh_sessions": e["n_sessions"],
        "fresh_windows": e["n_windows"],
        "ordertrack_mae_ft": round(e["mae_ft"], 3),
        "oracle_mae_ft": round(refs["oracle"]["mae_ft"], 3),
        "nominal_speed_mae_ft": round(refs["nominal_speed"]["mae_ft"], 3),
        "ratio_to_oracle": round(e["mae_ft"] / refs["oracle"]["mae_ft"], 3),
        "ratio_to_nominal_table": round(e["mae_ft"] / refs["nominal_speed"]["mae_ft"], 3),
        "speed_rmse_mph": round(e["speed_rmse_mph"], 3),
        "own_test_sessions_mae_ft": round(t["mae_ft"], 3),
        "note": "one fold model (fold 0 of the session protocol), scored on every window of "
        "the fresh set; the oracle and the table are fitted on the same training sessions",
    }


def quickstart(work: Path, env: dict) -> dict:
    from test_quickstart import quickstart_commands

    qs = work / "quickstart"
    qs.mkdir()
    steps = []
    for cmd in quickstart_commands():
        r = run(cmd, qs, env)
        steps.append({"command": cmd, "wall_s": r["wall_s"]})
    return {"steps": steps, "total_s": round(sum(s["wall_s"] for s in steps), 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--car-seed", type=int, default=4242)
    ap.add_argument("--skip-quickstart", action="store_true")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="brakedist-tracker-") as tmp:
        work = Path(tmp)
        env = {**os.environ, "BRAKEDIST_CACHE": str(work / "cache"), "MPLBACKEND": "Agg"}
        env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
        record = {"fit_cost": fit_cost(work, env), "held_out": held_out(work, env, args.car_seed)}
        if not args.skip_quickstart:
            record["quickstart"] = quickstart(work, env)
    print(json.dumps(record, indent=2))
    write_result(args.out, record)


if __name__ == "__main__":
    main()
