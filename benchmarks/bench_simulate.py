"""Wall time of ``brakedist simulate`` for the default data set (the paper's protocol).

Runs the CLI in a subprocess (50 sessions at 25 kHz, seed 0, ``--quiet``: no summary
or validation pass) into a temp folder, best of ``--repeats`` runs, and reports seconds,
sessions per second and the megabytes written. Goal: the default data set in under
2 minutes on the machine at hand. Results go to benchmarks/results/simulate.json.

Run: ``.venv/bin/python benchmarks/bench_simulate.py [--repeats 1] [--sessions-per-surface 25]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy
from _provenance import write_result

GOAL_S = 120.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=1, help="runs (best kept)")
    ap.add_argument("--sessions-per-surface", type=int, default=25, help="paper: 25")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "simulate.json")
    args = ap.parse_args()

    exe = Path(sys.executable).with_name("brakedist")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "brakedist.cli"]
    tmp = Path(tempfile.mkdtemp(prefix="bench-simulate-"))
    try:
        best, mb, n_files = float("inf"), 0.0, 0
        for i in range(args.repeats):
            out = tmp / f"run{i}"
            t0 = time.perf_counter()
            subprocess.run(
                [*cmd, "simulate", str(out), "--quiet"]
                + ["--sessions-per-surface", str(args.sessions_per_surface)],
                check=True,
            )
            best = min(best, time.perf_counter() - t0)
            files = [p for p in out.rglob("*") if p.is_file()]
            mb = sum(p.stat().st_size for p in files) / 1e6
            n_files = len(list((out / "brake_data_csv").glob("*.csv")))
            shutil.rmtree(out, ignore_errors=True)
        sessions = 2 * args.sessions_per_surface
        assert n_files == sessions, (n_files, sessions)
        result = {
            "what": f"brakedist simulate (paper protocol, {sessions} sessions at 25 kHz, "
            f"seed 0, --quiet) in a subprocess, best of {args.repeats}",
            "machine": {
                "cpus": os.cpu_count(),
                "python": platform.python_version(),
                "numpy": np.__version__,
                "scipy": scipy.__version__,
            },
            "data": {"sessions": sessions, "fs_hz": 25000.0, "written_mb": round(mb, 1)},
            "simulate_s": round(best, 2),
            "sessions_per_s": round(sessions / best, 3),
            "written_mb_per_s": round(mb / best, 1),
            "goal_s": GOAL_S,
            "goal_under_2_minutes": bool(best < GOAL_S),
        }
        write_result(args.out, result)
        print(json.dumps(result, indent=2))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
