"""Ingest throughput of the data layer, side by side with raw pyarrow.

Writes its own data set in the contract's format (8 sessions of 10 s at 25 kHz of
random noise) into a temp folder, then measures, best of 3 each:

- ``raw``: ``pyarrow.csv.read_csv`` of every session CSV (default options);
- ``cold``: ``load_dataset`` with an empty cache: read, hash, parse, validate, write cache;
- ``cached``: ``load_dataset`` on a warm cache plus summing every session's array
  (the stat index trusted, as for any data set written more than 2 s before);
- ``cached_rehash``: the same with the stat index distrusted (every file re-hashed),
  the path taken right after a file changed.

Goals: cold ingest at least half raw pyarrow's throughput; cached reload at least 10x
faster than the raw CSV read. Results go to benchmarks/results/ingest.json.

Run: ``.venv/bin/python benchmarks/bench_ingest.py [--sessions 8] [--seconds 10]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow
import pyarrow.csv as pacsv
from _provenance import write_result

from brakedist.data import cache as cache_mod
from brakedist.data.dataset import load_dataset
from brakedist.data.layout import SessionEntry
from brakedist.data.writer import write_dataset

FS = 25000.0


def best_of(n: int, fn: Callable[[], object], setup: Callable[[], object] | None = None) -> float:
    """Shortest wall time of ``n`` runs of ``fn`` (``setup`` runs untimed before each)."""
    times = []
    for _ in range(n):
        if setup is not None:
            setup()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sessions", type=int, default=8, help="number of sessions")
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each session in s")
    ap.add_argument("--repeats", type=int, default=3, help="runs per measurement (best kept)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "ingest.json")
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="bench-ingest-"))
    try:
        rng = np.random.default_rng(0)
        n = int(args.seconds * FS)
        entries = [
            SessionEntry(20.0, f"s{i:02d}.csv", 1000, n - 1000, 20.0, "asphalt")
            for i in range(args.sessions)
        ]

        def signals():
            for e in entries:
                yield e.file, (rng.standard_normal((n, 3)) * 0.01).astype(np.float32)

        # Time the writer on its own: the simulator writes ~14 M rows with it.
        sigs = list(signals())
        t0 = time.perf_counter()
        root = write_dataset(tmp / "ds", entries, sigs, FS)
        write_s = time.perf_counter() - t0
        del sigs
        files = sorted((root / "brake_data_csv").glob("*.csv"))
        # Pretend the data set was written a while ago, as it would be in use.
        old = time.time() - 60
        for f in files:
            os.utime(f, (old, old))
        mb = sum(f.stat().st_size for f in files) / 1e6
        rows = n * len(files)

        def raw() -> None:
            for f in files:
                pacsv.read_csv(f)

        caches = tmp / "caches"

        def fresh_cache() -> None:
            shutil.rmtree(caches, ignore_errors=True)

        def cold() -> None:
            load_dataset(root, cache_dir=caches)

        def cached() -> None:
            ds = load_dataset(root, cache_dir=caches)
            total = 0.0
            for i in range(ds.n_sessions):
                total += float(ds.signal(i).sum(dtype=np.float64))

        # Interleaved, so load from other processes on the machine hits both alike.
        raw_s, cold_s = float("inf"), float("inf")
        for _ in range(args.repeats):
            raw_s = min(raw_s, best_of(1, raw))
            cold_s = min(cold_s, best_of(1, cold, setup=fresh_cache))
        cold()  # leave a warm cache and a trusted stat index
        cached_s = best_of(args.repeats, cached)
        saved = cache_mod.RACY_NS
        cache_mod.RACY_NS = 1 << 62  # distrust every stat entry: re-hash each file
        try:
            rehash_s = best_of(args.repeats, cached)
        finally:
            cache_mod.RACY_NS = saved

        ingest_ratio = raw_s / cold_s  # our throughput / raw throughput
        reload_speedup = raw_s / cached_s
        result = {
            "what": "data-layer ingest vs raw pyarrow.csv.read_csv, best of "
            f"{args.repeats}, same files, one run",
            "machine": {
                "cpus": os.cpu_count(),
                "python": platform.python_version(),
                "pyarrow": pyarrow.__version__,
                "numpy": np.__version__,
            },
            "data": {"sessions": len(files), "rows": rows, "csv_mb": round(mb, 1), "fs_hz": FS},
            "write_s": round(write_s, 4),
            "write_rows_per_s": round(rows / write_s),
            "raw_pyarrow_s": round(raw_s, 4),
            "raw_pyarrow_mb_per_s": round(mb / raw_s, 1),
            "cold_ingest_s": round(cold_s, 4),
            "cold_ingest_mb_per_s": round(mb / cold_s, 1),
            "cached_reload_s": round(cached_s, 4),
            "cached_reload_rehash_s": round(rehash_s, 4),
            "ingest_vs_raw_throughput": round(ingest_ratio, 3),
            "reload_speedup_vs_raw": round(reload_speedup, 1),
            "reload_rehash_speedup_vs_raw": round(raw_s / rehash_s, 1),
            "goal_ingest_at_least_half_raw": bool(ingest_ratio >= 0.5),
            "goal_reload_at_least_10x_faster": bool(reload_speedup >= 10),
        }
        write_result(args.out, result)
        print(json.dumps(result, indent=2))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
