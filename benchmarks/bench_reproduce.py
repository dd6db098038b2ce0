"""Wall time of ``brakedist reproduce`` per profile, stage by stage.

Runs the reproduction (simulating the default data set unless ``--data`` is given) and
writes benchmarks/results/reproduce_<profile>_<cpu>.json (``<cpu>``: ``amx``, ``avx2``, ...;
``--estimate``: reproduce_paper_estimate.json) with the stage timings that
``reproduce`` records itself, the machine, and whether the profile's goal is met
(default: within 25 minutes on 2 cores; quick: within 2 minutes; paper: no goal on a
CPU, it is meant for a GPU). ``--existing RUN`` reads the timings of a run already made
instead of running again (same measurement, recorded by the run itself).

``--estimate`` (for the ``paper`` profile, whose full run takes hours on a CPU) times every
run the profile makes with 1 and with 2 epochs, on fold 0 with all training windows at the
profile's preset: the difference is one epoch's cost, the rest (building the model, the
first batches' warm-up, the test evaluation, the files) is paid once a run, so a run of E
epochs is estimated as ``fixed + E x epoch``, times the folds it would run (timing one
epoch and multiplying by E, as this script did before, charged the fixed part E times).
The JSON says it is an estimate. Simulation and loading are measured, not estimated.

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

from _provenance import RESULTS, cpu_tag, write_result

from brakedist.runfolder import ReproductionFolder

ROW_KEYS = ("protocol", "model", "kind", "n_folds", "mae_ft_mean", "mae_ft_std", "note", "seconds")
GOALS_S = {"quick": 120.0, "default": 1500.0}  # the default profile's goal: 25 min on 2 cores


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="quick", choices=("quick", "default", "paper"))
    ap.add_argument("--data", type=Path, default=None, help="data set (default: simulate)")
    ap.add_argument("--existing", type=Path, default=None, help="read timings of this run")
    ap.add_argument("--out", type=Path, default=None, help="JSON to write")
    ap.add_argument("--estimate", action="store_true", help="one epoch per run, extrapolated")
    ap.add_argument("--note", default="", help="how it was run (load, fresh clone, install time)")
    args = ap.parse_args()

    if args.estimate:
        record = estimate(args.profile, args.data)
        out = args.out or RESULTS / f"reproduce_{args.profile}_estimate.json"
        write_result(out, record)
        print(json.dumps(record, indent=2))
        return
    if args.existing:
        results = json.loads(ReproductionFolder(args.existing).results_json.read_text())
        wall = results["timings"]["total_s"]
    else:
        from brakedist.experiments.reproduce import reproduce

        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            results = reproduce(args.data, Path(tmp) / "run", args.profile, progress=False)
            results = results.to_dict()
            wall = time.perf_counter() - t0
    import torch  # the machine record below (reproduce has loaded it already)

    from brakedist.train.hardware import cpu_has_bf16

    goal = GOALS_S.get(args.profile)
    record = {
        "what": f"brakedist reproduce --profile {args.profile}, wall time by stage",
        # where this script runs (with --existing: read it as the run's only if it ran here)
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            # torch's kernel level and whether --precision auto can take bf16 here
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "cpu_has_bf16": cpu_has_bf16(),
            **{k: results["versions"][k] for k in ("torch", "lightning", "numpy")},
        },
        "profile": args.profile,
        "data_simulated": "simulate_s" in results["timings"],
        "n_sessions": results["dataset"]["n_sessions"],
        "timings_s": {k: round(v, 2) for k, v in results["timings"].items()},
        "total_s": round(wall, 2),
        "total_min": round(wall / 60, 2),
        "goal_s": goal,
        "goal_met": None if goal is None else bool(wall <= goal),
        "headline": results.get("headline", {}),
        # the fresh-session table (every model on sessions no choice was made on): the
        # README's results table is generated from it (benchmarks/readme_table.py)
        "fresh": results.get("fresh"),
        # every row, as results.md has it: what was trained (the note names preset, epochs,
        # window budget, protocols and precision) and its error over folds
        "rows": [{k: r.get(k) for k in ROW_KEYS} for r in results.get("rows", [])],
        "note": args.note,
    }
    out = args.out or RESULTS / f"reproduce_{args.profile}_{cpu_tag()}.json"
    write_result(out, record)
    print(json.dumps(record, indent=2))


def estimate(profile: str, data: Path | None) -> dict:
    """Extrapolate a profile's wall time from one timed epoch of each of its runs."""
    from brakedist.data import load_dataset
    from brakedist.data.layout import sweep_lengths
    from brakedist.experiments.profiles import get_profile
    from brakedist.experiments.runs import train_run
    from brakedist.runfolder import RunSpec
    from brakedist.sim import ProtocolConfig, simulate_dataset

    prof = get_profile(profile)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        if data is None:
            data = simulate_dataset(Path(tmp) / "data", ProtocolConfig(), progress=False)
        t_sim = time.perf_counter() - t0
        t0 = time.perf_counter()
        ds = load_dataset(data)
        t_load = time.perf_counter() - t0

        def timed(model, protocol, length, preset, overrides, max_windows, epochs):
            spec = RunSpec(
                str(data),
                model,
                protocol,
                0,
                length,
                preset,
                overrides={**overrides, "epochs": epochs, "patience": epochs + 1},
                max_train_windows=max_windows,
            )
            t = time.perf_counter()
            out = Path(tmp) / f"{model}_{protocol}_{length}_{epochs}"
            train_run(spec, out, ds=ds, progress=False)
            return time.perf_counter() - t

        def one_epoch(*args) -> tuple[float, float]:
            """(per-epoch cost, once-a-run cost), s, from runs of 1 and 2 epochs."""
            t1, t2 = timed(*args, 1), timed(*args, 2)
            per = max(t2 - t1, 0.0)
            return per, max(t1 - per, 0.0)

        from brakedist.train.config import TrainConfig

        rows, total = [], t_sim + t_load
        sweep_epochs = TrainConfig.from_preset(prof.sweep_preset, **prof.sweep_overrides).epochs
        lengths = list(prof.sweep_lengths or sweep_lengths())
        for protocol in ("paper", "session"):
            for L in lengths:
                s, once = one_epoch(
                    "linear", protocol, L, prof.sweep_preset, prof.sweep_overrides, None
                )
                rows.append(
                    {
                        "run": f"sweep linear L={L} {protocol}",
                        "epoch_s": round(s, 2),
                        "once_s": round(once, 2),
                        "epochs": sweep_epochs,
                        "runs": 1,
                    }
                )
                total += once + s * sweep_epochs
        for plan in prof.models:
            epochs = TrainConfig.from_preset(plan.preset, **plan.overrides).epochs
            for protocol, folds in (("paper", prof.paper_folds), ("session", prof.session_folds)):
                if protocol not in plan.protocols:
                    continue
                s, once = one_epoch(
                    plan.name, protocol, None, plan.preset, plan.overrides, plan.max_train_windows
                )
                runs = len(folds) * (1 + len(plan.ensemble_seeds))
                rows.append(
                    {
                        "run": f"{plan.name} {protocol}",
                        "epoch_s": round(s, 2),
                        "once_s": round(once, 2),
                        "epochs": epochs,
                        "runs": runs,
                    }
                )
                total += (once + s * epochs) * runs
    return {
        "what": f"ESTIMATE of brakedist reproduce --profile {profile}: each run timed with 1 "
        "and 2 epochs (fold 0, the profile's preset and window budget); once-a-run cost + "
        "epochs x the per-epoch difference, times its folds; early stopping would only "
        "shorten it",
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "profile": profile,
        "simulate_s": round(t_sim, 2),
        "load_s": round(t_load, 2),
        "runs": rows,
        "estimated_total_s": round(total, 1),
        "estimated_total_h": round(total / 3600, 2),
    }


if __name__ == "__main__":
    main()
