"""Run every benchmark in turn; each writes its JSON under benchmarks/results/.

Run: ``make bench`` (or ``.venv/bin/python benchmarks/run_all.py``). The default
profile's reproduction (~20 min) is left out unless ``--with-default`` is given.
``check_intervals.py`` needs a trained run and fresh sets of its car: they are made first
(the default set, a specnet run on it, three 100-session fresh sets and a 60-pitch tyre's
set) under ``--work DIR`` (default: a temporary folder, removed at the end; about 5 GB).
``--dry-run`` prints the commands and runs none.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).parent
#: Seeds of check_intervals' fresh sets (the car is the default set's: --car-seed 0).
FRESH_SEEDS = (2000, 3000, 5000)
TYRE = "[tire]\npitches = 60\n"


def _intervals_jobs(work: Path) -> list[list[str]]:
    """check_intervals.py and what it needs, made under ``work``: CLI commands, then it."""
    bd = str(Path(sys.executable).with_name("brakedist"))
    data, run, tyre = work / "data", work / "run_specnet", work / "tyre60"
    sets = [work / f"fresh{s}" for s in FRESH_SEEDS]
    fresh = [
        [bd, "simulate", str(p), "--seed", str(s), "--car-seed", "0"]
        + ["--sessions-per-surface", "50", "--force"]
        for p, s in zip(sets, FRESH_SEEDS, strict=True)
    ]
    return [
        [bd, "simulate", str(data), "--force"],
        [bd, "train", str(data), "--model", "specnet", "--quiet", "--out", str(run)],
        *fresh,
        [bd, "simulate", str(tyre), "--seed", "6000", "--car-seed", "0"]
        + ["--sessions-per-surface", "10", "--params", str(work / "tyre60.toml"), "--force"],
        ["check_intervals.py", "--run", str(run), "--sets", *map(str, sets), "--tyre", str(tyre)],
    ]


def main() -> None:
    dry = "--dry-run" in sys.argv
    given = sys.argv.index("--work") + 1 if "--work" in sys.argv else None
    work = Path(sys.argv[given]) if given else Path(tempfile.mkdtemp(prefix="brakedist-bench-"))
    jobs = [
        ["bench_ingest.py"],
        ["bench_simulate.py"],
        ["bench_memory.py"],
        ["bench_reproduce.py", "--profile", "quick"],
        ["bench_inference.py"],
        ["bench_stream.py"],
        ["bench_train.py"],
        *_intervals_jobs(work),
    ]
    if "--with-default" in sys.argv:
        jobs.append(["bench_reproduce.py", "--profile", "default"])
    try:
        if not dry:
            work.mkdir(parents=True, exist_ok=True)
            (work / "tyre60.toml").write_text(TYRE)
        for job in jobs:
            if job[0].endswith(".py"):  # a benchmark script
                script = HERE / job[0]
                if not script.is_file():
                    print(f"skip {job[0]} (missing)")
                    continue
                cmd = [sys.executable, str(script), *job[1:]]
            else:  # a brakedist command that prepares one
                cmd = job
            print(f"== {' '.join(job)}", flush=True)
            if not dry:
                subprocess.run(cmd, check=True)
    finally:
        if given is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
