"""Run every benchmark in turn; each writes its JSON under benchmarks/results/.

Run: ``make bench`` (or ``.venv/bin/python benchmarks/run_all.py``). The default
profile's reproduction (~20 min) is left out unless ``--with-default`` is given.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).parent


def main() -> None:
    jobs = [
        ["bench_ingest.py"],
        ["bench_simulate.py"],
        ["bench_memory.py"],
        ["bench_reproduce.py", "--profile", "quick"],
        ["bench_inference.py"],
        ["bench_stream.py"],
        ["bench_train.py"],
    ]
    if "--with-default" in sys.argv:
        jobs.append(["bench_reproduce.py", "--profile", "default"])
    for job in jobs:
        script = HERE / job[0]
        if not script.is_file():
            print(f"skip {job[0]} (missing)")
            continue
        print(f"== {' '.join(job)}", flush=True)
        subprocess.run([sys.executable, str(script), *job[1:]], check=True)


if __name__ == "__main__":
    main()
