"""`brakedist stream`: per-hop latency against the hop's duration, and RSS over a long stream.

A generator process writes session-CSV rows (a simulated session's constant-speed span,
looped, with a continuous clock) into a pipe, first as fast as the stream takes them (a
flood: an hour of rows in minutes, for the memory), then at the sensor's pace (blocks of
20 ms, as an ADC driver delivers them, for the latency without the generator hogging a
core); ``brakedist stream MODEL``
reads the pipe; this script reads its JSON lines (each carries ``latency_ms``: from reading
the row that completes the hop to the line's serialisation) and samples the stream
process's RSS from /proc every few seconds. ``cpu_ms`` (the stream's own CPU time in the
hop) tells computing from waiting for a shared core.

Goals: p99 latency < 10 % of the hop (12.6 ms at L = 6288, 25 kHz); RSS flat.

Run: ``nice .venv/bin/python benchmarks/bench_stream.py [--model M ...] [--seconds 3600]``.
Without ``--model`` a small specnet run is trained (quick preset) and exported to ONNX in a
temporary folder, and both the ONNX and the torch path are measured.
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

import numpy as np
from _provenance import write_result

OUT = Path(__file__).parent / "results" / "stream.json"
BIN = Path(sys.executable).parent / "brakedist"

# The generator, run as its own process: loops one session's samples with a continuous clock.
GEN = r"""
import sys, time, numpy as np
from brakedist.data.session import read_session
sig, fs = read_session(sys.argv[1], sys.argv[1])
seconds = float(sys.argv[2])
sig = sig[int(sys.argv[3]) : int(sys.argv[4])]  # the constant-speed span, looped
paced = sys.argv[5] == "1"  # rows at the sensor's pace (blocks of 20 ms), else a flood
rows = [b",%.9g,%.9g,%.9g\n" % tuple(r) for r in sig.astype(float)]
out = sys.stdout.buffer
out.write(b"time_s,ax_g,ay_g,az_g\n")
n_total = int(seconds * fs)
i = 0
block = 500 if paced else 25000
t0 = time.perf_counter()
try:
    while i < n_total:
        m = min(block, n_total - i)
        out.write(b"".join(b"%.6f" % ((i + j) / fs) + rows[(i + j) % len(rows)]
                           for j in range(m)))
        i += m
        if paced:
            out.flush()
            time.sleep(max(0.0, i / fs - (time.perf_counter() - t0)))
except BrokenPipeError:
    pass
"""


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def measure(
    model: str,
    session_csv: str,
    span: tuple[int, int],
    seconds: float,
    sample_every_s: float = 5.0,
    paced: bool = False,
) -> dict:
    """Stream ``seconds`` of rows through ``brakedist stream model``; latency and RSS."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    gen = subprocess.Popen(
        [
            sys.executable,
            "-c",
            GEN,
            session_csv,
            str(seconds),
            str(span[0]),
            str(span[1]),
            "1" if paced else "0",
        ],
        stdout=subprocess.PIPE,
    )
    st = subprocess.Popen(
        [str(BIN), "stream", model],
        stdin=gen.stdout,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )
    gen.stdout.close()
    t0 = time.perf_counter()
    lat, cpu, flags, rss, kinds = [], [], 0, [], {}
    next_sample = 0.0
    last_t = 0.0
    for line in st.stdout:
        rec = json.loads(line)
        if "latency_ms" in rec and rec.get("estimate_ft") is not None:
            lat.append(rec["latency_ms"])
            cpu.append(rec["cpu_ms"])
        flags += bool(rec["flags"])
        for f in rec["flags"]:
            kinds[f] = kinds.get(f, 0) + 1
        last_t = rec["time_s"]
        now = time.perf_counter() - t0
        if now >= next_sample:
            r = _rss_mb(st.pid)
            if r is not None:
                rss.append([round(now, 1), round(last_t, 1), round(r, 1)])
            next_sample = now + sample_every_s
    st.wait()
    gen.wait()
    wall = time.perf_counter() - t0
    err = st.stderr.read().decode()[-300:]
    lat, cpu = np.asarray(lat), np.asarray(cpu)
    # RSS after the first minute of stream time (imports and the model settled) to the end.
    settled = [r for r in rss if r[1] >= 60.0] or rss
    return {
        "model": model,
        "stream_seconds": seconds,
        "paced": paced,
        "stream_seconds_reached": last_t,
        "wall_seconds": wall,
        "speed_x_real_time": last_t / wall if wall else None,
        "hops": int(lat.size),
        "flagged_lines": flags,
        "flags": kinds,
        "latency_ms": {
            "p50": float(np.percentile(lat, 50)),
            "p99": float(np.percentile(lat, 99)),
            "max": float(lat.max()),
        },
        "cpu_ms": {  # the stream's own CPU time in the hop: latency minus waiting for a core
            "p50": float(np.percentile(cpu, 50)),
            "p99": float(np.percentile(cpu, 99)),
        },
        "rss_mb_samples": rss,
        "rss_mb_settled_first": settled[0][2] if settled else None,
        "rss_mb_last": rss[-1][2] if rss else None,
        "rss_growth_mb": (rss[-1][2] - settled[0][2]) if settled else None,
        "exit_status": st.returncode,
        "stderr_tail": err,
    }


def _quick_model(tmp: Path) -> tuple[list[str], Path]:
    """Train a small specnet run and export it: ([model.onnx, RUN], its data set)."""
    data = tmp / "data"
    run = tmp / "run"
    subprocess.run(
        [str(BIN), "simulate", str(data), "--sessions-per-surface", "3", "--quiet"], check=True
    )
    subprocess.run(
        [
            str(BIN),
            "train",
            str(data),
            "--model",
            "specnet",
            "--preset",
            "quick",
            "--quiet",
            "--out",
            str(run),
        ],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    subprocess.run(
        [str(BIN), "calibrate", str(run), "--data", str(data), "--quiet"],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    subprocess.run([str(BIN), "export", str(run), "--quiet"], check=True, stdout=subprocess.DEVNULL)
    return [str(run / "model.onnx"), str(run)], data


def _span(data: Path, csv_name: str) -> tuple[int, int]:
    """The valid (constant-speed) span of a session, from data_entry.csv."""
    from brakedist.data.dataset import load_dataset

    ds = load_dataset(data, progress=False)
    e = next(e for e in ds.entries if e.file == csv_name)
    return e.valid_start, e.valid_stop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", nargs="*", default=None, help="model files (MODEL.onnx, RUN)")
    ap.add_argument(
        "--data",
        default=None,
        help="data set whose first session is looped (its valid span; default: simulated)",
    )
    ap.add_argument(
        "--seconds",
        type=float,
        nargs="+",
        default=[3600.0],
        help="stream length, s (one for all models, or one per model)",
    )
    ap.add_argument(
        "--paced-seconds",
        type=float,
        default=120.0,
        help="length of the second run per model, rows at the sensor's pace",
    )
    ap.add_argument("--out", default=str(OUT))
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-stream-") as tmp:
        tmp = Path(tmp)
        models, data = a.model, a.data
        if not models:
            models, data = _quick_model(tmp)
        if data is None:
            ap.error("--data is needed with --model")
        session = sorted((Path(data) / "brake_data_csv").glob("*.csv"))[0]
        span = _span(Path(data), session.name)
        L, fs = 6288, 25_000.0
        hop_ms = (L // 2) / fs * 1e3
        runs = []
        secs = a.seconds * len(models) if len(a.seconds) == 1 else a.seconds
        if len(secs) != len(models):
            ap.error("--seconds: one value, or one per model")
        for m, sec in zip(models, secs, strict=True):
            for paced in (False, True):
                r = measure(m, str(session), span, a.paced_seconds if paced else sec, paced=paced)
                r["looped_span_rows"] = list(span)
                r["p99_fraction_of_hop"] = r["latency_ms"]["p99"] / hop_ms
                runs.append(r)
                lt = r["latency_ms"]
                print(
                    f"{m} ({'paced' if paced else 'flood'}): p50 {lt['p50']:.2f} ms, "
                    f"p99 {lt['p99']:.2f} ms ({r['p99_fraction_of_hop']:.1%} of the "
                    f"{hop_ms:.2f} ms hop), CPU p99 {r['cpu_ms']['p99']:.2f} ms, RSS "
                    f"{r['rss_mb_settled_first']} -> {r['rss_mb_last']} MB over "
                    f"{r['stream_seconds_reached']:.0f} s of stream in "
                    f"{r['wall_seconds']:.0f} s",
                    flush=True,
                )
    res = {
        "hop_ms": hop_ms,
        "goal": "p99 latency < 10 % of the hop; RSS flat over a one-hour stream",
        "runs": runs,
        "note": "2 shared CPU cores, OMP_NUM_THREADS=1 for the stream; the generator and the "
        "stream share the cores, so latencies are upper bounds",
    }

    write_result(a.out, res)


if __name__ == "__main__":
    main()
