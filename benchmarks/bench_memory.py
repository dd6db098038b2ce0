"""Peak memory of ``validate`` and ``predict`` against input size, and of a zip bomb's refusal.

Each figure is the peak resident set (``VmHWM``) of one ``brakedist`` child process, read
as it exits (``ru_maxrss`` from ``wait4`` would include the forking parent's image).

- ``validate`` of a one-session data set, cold cache, sessions of 2-128 s at 25 kHz
  (2.3-147 MB of CSV);
- ``predict`` of a quick linear run on the same session CSVs;
- ``validate`` of a data set whose sessions zip holds a 1 GiB member (5.5 MB on disk): the
  goal is a refusal under 500 MB.

The slope (MB of peak RSS per MB of CSV) says what a bigger file costs; the intercept is
the interpreter and its imports. Results go to benchmarks/results/memory.json.

Run: ``.venv/bin/python benchmarks/bench_memory.py [--seconds 2,8,32,128]``
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
from _provenance import write_result

from brakedist.data.layout import SessionEntry
from brakedist.data.writer import write_dataset

FS = 25000.0
CHILD = """
import os, sys
from brakedist.cli import main
sys.argv[0] = "brakedist"
try:
    main()
finally:
    with open("/proc/self/status") as f:
        hwm = [ln.split()[1] for ln in f if ln.startswith("VmHWM")][0]
    with open(os.environ["BENCH_RSS"], "w") as f:
        f.write(hwm)
"""


def run(*args: object, env: dict[str, str]) -> dict:
    """One ``brakedist`` child: exit status, wall time, peak RSS (MiB), last stderr line."""
    with tempfile.TemporaryDirectory() as scratch:
        rss = Path(scratch) / "rss"
        t0 = time.perf_counter()
        p = subprocess.run(
            [sys.executable, "-c", CHILD, *map(str, args)],
            env={**os.environ, **env, "BENCH_RSS": str(rss)},
            capture_output=True,
            text=True,
        )
        wall = time.perf_counter() - t0
        peak = int(rss.read_text()) / 1024 if rss.exists() else None
    lines = p.stderr.strip().splitlines()
    return {
        "exit": p.returncode,
        "seconds": round(wall, 2),
        "peak_rss_mb": None if peak is None else round(peak, 1),
        "stderr_last": lines[-1][:200] if lines else "",
    }


def fit_line(xs: list[float], ys: list[float]) -> dict[str, float]:
    slope, intercept = np.polyfit(np.asarray(xs), np.asarray(ys), 1)
    return {"slope_mb_per_mb": round(float(slope), 3), "intercept_mb": round(float(intercept), 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", default="2,8,32,128", help="session lengths in s")
    ap.add_argument("--bomb-mb", type=int, default=1024, help="inflated size of the bomb, MiB")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "memory.json")
    args = ap.parse_args()
    lengths = [float(s) for s in args.seconds.split(",")]

    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        env = {"BRAKEDIST_CACHE": str(tmp / "cache"), "MPLCONFIGDIR": str(tmp / "mpl")}
        rng = np.random.default_rng(0)

        # A quick run to predict with (the tiny set of the tests: 12 noise sessions).
        sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))
        from conftest import write_tiny_dataset

        tiny = write_tiny_dataset(tmp / "tiny")
        trained = run(
            "train", tiny, "--model", "linear", "--preset", "quick", "--epochs", "1",
            "--quiet", "--out", tmp / "run", env=env,
        )  # fmt: skip
        assert trained["exit"] == 0, trained

        rows = []
        for sec in lengths:
            n = int(sec * FS)
            sig = rng.normal(0, 0.01, (n, 3)).astype(np.float32)
            e = SessionEntry(20.0, "s.csv", 0, min(n, 10000), 20.0, "asphalt")
            ds = write_dataset(tmp / f"ds{sec:g}", [e], [("s.csv", sig)], FS, force=True)
            csv = ds / "brake_data_csv" / "s.csv"
            mb = csv.stat().st_size / 2**20
            cold = {**env, "BRAKEDIST_CACHE": str(tmp / f"cache{sec:g}")}
            v = run("validate", ds, "--quiet", "--json", env=cold)
            p = run("predict", tmp / "run", csv, "--start", 0, "--stop", min(n, 60000), env=env)
            rows.append({"seconds_of_data": sec, "rows": n, "csv_mb": round(mb, 1),
                         "validate": v, "predict": p})  # fmt: skip
            print(
                f"{sec:>6g} s  {mb:7.1f} MB CSV  validate {v['peak_rss_mb']} MB ({v['seconds']} s)"
                f"  predict {p['peak_rss_mb']} MB ({p['seconds']} s)"
            )

        # The bomb: the tiny set zipped, one member swapped for 1 GiB of "0,0,0,0" rows.
        zds = write_tiny_dataset(tmp / "bomb", zip=True)
        z = zds / "brake_data_csv.zip"
        with zipfile.ZipFile(z) as zf:
            keep = {n: zf.read(n) for n in zf.namelist() if not n.endswith("session_03.csv")}
        with zipfile.ZipFile(z, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
            with zf.open("brake_data_csv/session_03.csv", "w", force_zip64=True) as fh:
                fh.write(b"time_s,ax_g,ay_g,az_g\n")
                chunk = b"0,0,0,0\n" * (1 << 17)
                for _ in range(args.bomb_mb):
                    fh.write(chunk)
            for n, data in keep.items():
                zf.writestr(n, data)
        with zipfile.ZipFile(z) as zf:
            info = zf.getinfo("brake_data_csv/session_03.csv")
        bomb = run("validate", zds, "--quiet", env=env)
        bomb.update(inflated_mb=info.file_size / 2**20, compressed_mb=info.compress_size / 2**20)
        print(
            f"bomb {bomb['inflated_mb']:.0f} MiB from {bomb['compressed_mb']:.1f} MiB: exit "
            f"{bomb['exit']}, peak {bomb['peak_rss_mb']} MB, {bomb['seconds']} s"
        )

    xs = [r["csv_mb"] for r in rows]
    result = {
        "benchmark": "memory",
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "sizes": rows,
        "validate_fit": fit_line(xs, [r["validate"]["peak_rss_mb"] for r in rows]),
        "predict_fit": fit_line(xs, [r["predict"]["peak_rss_mb"] for r in rows]),
        "zip_bomb": bomb,
        "goal": "a 1 GiB zip bomb refused (exit 2) with peak RSS under 500 MB",
        "goal_met": bomb["exit"] == 2 and (bomb["peak_rss_mb"] or 1e9) < 500,
    }
    write_result(args.out, result)
    print(f"validate: {result['validate_fit']}; predict: {result['predict_fit']}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
