"""Training throughput per model, fp32 vs bf16 autocast, against matmul peaks measured here.

For each model: an SGD training step (forward, L1 loss, backward, step) on random windows
of the model's length, batch 32, as ``fit`` runs it (``BrakeRegressor``, normalisation
inside), in windows per second; fp32, bf16 autocast (what Lightning's ``bf16-mixed`` does),
and for resnet2d channels-last variants; optionally ``torch.compile`` (compile time
reported apart). In the same run: a 2048-square ``torch.matmul`` in fp32 and bf16 on 1 and 2
threads, in GFLOP/s, and each model's achieved FLOP rate (3x the forward multiply-adds x 2
per window) as a share of the peak of its precision. Also this CPU's kind and the default
precision ``resolve_precision`` picks per model on it. Results go to
benchmarks/results/train_<cpu>.json (``amx``, ``avx512bf16``, ``avx2``, ...), each step time
kept, with the speed-up per round (the variant against fp32 in the same round) and the load
average before and after each model: wall times beside other jobs are noisy upper bounds.

Run: ``.venv/bin/python benchmarks/bench_train.py [--quick] [--compile] [--models a,b]``
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from _provenance import RESULTS, cpu_tag, write_result

from brakedist.train.hardware import fp32_head

MODELS = ("resnet2d", "resnet1d", "specnet", "physnet", "resnet1d_gap", "linear")


def matmul_gflops(dtype: torch.dtype, threads: int, n: int, seconds: float) -> float:
    """Best GFLOP/s of an n x n matmul over about ``seconds``."""
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
        torch.matmul(a, b)
        best, t_end = 0.0, time.perf_counter() + seconds
        while time.perf_counter() < t_end:
            t0 = time.perf_counter()
            torch.matmul(a, b)
            best = max(best, 2 * n**3 / (time.perf_counter() - t0) / 1e9)
        return best
    finally:
        torch.set_num_threads(old)


def _module(name: str):
    from brakedist.models.registry import default_length
    from brakedist.train.module import BrakeRegressor

    length = default_length(name)
    m = BrakeRegressor(name, length, 25_000.0, [0, 0, 1], [0.1, 0.1, 0.1])
    return m, length


def make_step(
    name: str, precision: str, batch: int, channels_last: bool = False, compile_: bool = False
):
    """A closure running one training step of ``name`` as configured, and its warm-up time."""
    torch.manual_seed(0)
    module, length = _module(name)
    if precision == "bf16":
        fp32_head(module.model)  # as fit() trains in bf16
    if channels_last:
        module = module.to(memory_format=torch.channels_last)
    module.train()
    net = torch.compile(module) if compile_ else module
    opt = torch.optim.SGD(module.parameters(), lr=1e-6, momentum=0.9)
    x = torch.randn(batch, 3, length) * 0.1
    x[:, 2] += 1.0
    y = torch.full((batch,), 30.0)
    ctx = (
        (lambda: torch.autocast("cpu", dtype=torch.bfloat16))
        if precision == "bf16"
        else contextlib.nullcontext
    )

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        with ctx():
            loss = F.l1_loss(net(x).float(), y)
        loss.backward()
        opt.step()

    t0 = time.perf_counter()
    step()
    step()
    return step, time.perf_counter() - t0


def interleaved(steps: dict, rounds: int) -> dict:
    """Each closure's step times, timed in interleaved rounds (A B C A B C ...).

    On a shared machine the load drifts; interleaving spreads the drift over every
    variant instead of biasing whichever ran in a busy minute, and a ratio taken within
    one round (see :func:`paired_ratio`) compares two variants under nearly the same load.
    """
    times: dict = {k: [] for k in steps}
    for _ in range(rounds):
        for k, fn in steps.items():
            t = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t)
    return times


def median(v: list[float]) -> float:
    """The median of ``v`` (the mean of the middle two for an even count)."""
    s, n = sorted(v), len(v)
    return s[n // 2] if n % 2 else (s[n // 2 - 1] + s[n // 2]) / 2


def paired_ratio(base: list[float], other: list[float]) -> dict:
    """``base[i] / other[i]`` per round (a speed-up of ``other``): median, min and max."""
    r = [b / o for b, o in zip(base, other, strict=True)]
    return {"median": round(median(r), 3), "min": round(min(r), 3), "max": round(max(r), 3)}


def load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (None where the OS has none)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: 2 models, few steps")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile")
    ap.add_argument("--models", default=None, help="comma-separated subset")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=None, help="timed rounds (default 9)")
    ap.add_argument("--note", default=None, help="stored with the result (how it was run)")
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help="default results/train_<cpu>.json, <cpu> one of amx, avx512bf16, avx512, avx2 "
        "(train_quick_<cpu>.json with --quick, so a smoke run keeps the real figures)",
    )
    args = ap.parse_args()
    if args.out is None:
        tag = cpu_tag().replace("_", "")  # avx512_bf16 -> avx512bf16, as the file is named
        name = f"train_quick_{tag}.json" if args.quick else f"train_{tag}.json"
        args.out = RESULTS / name
    from brakedist.models.registry import list_models
    from brakedist.train.hardware import cpu_kind, resolve_precision

    models = args.models.split(",") if args.models else list(MODELS)
    if args.quick:
        models = args.models.split(",") if args.models else ["specnet", "resnet1d"]
    steps = args.steps or (3 if args.quick else 9)
    mm_s = 0.3 if args.quick else 2.0
    threads = torch.get_num_threads()
    peaks = {
        f"{dt}_{t}t": matmul_gflops(getattr(torch, dt), t, 2048, mm_s)
        for dt in ("float32", "bfloat16")
        for t in sorted({1, min(2, os.cpu_count() or 1)})
    }
    peak = {
        "32": max(v for k, v in peaks.items() if k.startswith("float32")),
        "bf16": max(v for k, v in peaks.items() if k.startswith("bfloat16")),
    }
    macs = {i.name: i.macs for i in list_models()}
    rows = []
    loads: dict = {}
    load_start = load_average()
    for name in models:
        variants = [("32", False, False), ("bf16", False, False)]
        if name == "resnet2d":
            variants += [("32", True, False), ("bf16", True, False)]
            if args.compile:  # fp32 too: on a CPU without bf16 fp32 is what trains
                variants += [("32", True, True), ("bf16", True, True)]
        steps_, warm = {}, {}
        for v in variants:
            steps_[v], warm[v] = make_step(name, v[0], args.batch, v[1], v[2])
        load_before = load_average()
        times = interleaved(steps_, steps)
        del steps_
        loads[name] = {"before": load_before, "after": load_average()}
        base_times = times[("32", False, False)]
        for (prec, cl, comp), ts in times.items():
            t = median(ts)
            wps = args.batch / t
            flops = 3 * 2 * macs[name] * wps
            r = {
                "model": name,
                "precision": prec,
                "channels_last": cl,
                "compiled": comp,
                "windows_per_s": wps,
                "step_s_median": t,
                "step_s": [round(x, 4) for x in ts],
                "paired_speedup_vs_fp32": paired_ratio(base_times, ts),
                "warmup_s": warm[(prec, cl, comp)],
                "gflops": flops / 1e9,
                "share_of_peak": flops / 1e9 / peak[prec],
            }
            rows.append(r)
            print(
                f"{name:13s} {prec:4s} cl={cl!s:5s} compile={comp!s:5s} "
                f"{wps:8.1f} win/s  {100 * r['share_of_peak']:5.1f} % of {prec} peak"
                f"  (warm-up {r['warmup_s']:.1f} s)",
                flush=True,
            )
    load_end = load_average()
    speedup, paired, as_fit = {}, {}, {}
    for name in models:
        by = {
            (r["precision"], r["channels_last"]): r
            for r in rows
            if r["model"] == name and not r["compiled"]
        }
        base = by[("32", False)]["windows_per_s"]
        speedup[name] = {
            f"{p}{'_cl' if c else ''}": round(r["windows_per_s"] / base, 3)
            for (p, c), r in by.items()
        }
        paired[name] = {
            f"{p}{'_cl' if c else ''}": r["paired_speedup_vs_fp32"]["median"]
            for (p, c), r in by.items()
        }
        # bf16 against fp32 in the memory layout fit() trains the model in (channels-last
        # for the 2-d input), per round: what --precision decides between.
        cl = ("32", True) in by
        as_fit[name] = {
            "channels_last": cl,
            **paired_ratio(by[("32", cl)]["step_s"], by[("bf16", cl)]["step_s"]),
        }
    result = {
        "what": f"training step (SGD, L1, batch {args.batch}) windows/s per model, fp32 vs bf16 "
        f"autocast, median of {steps} interleaved rounds after 2 warm-up steps "
        "(warm-up includes torch.compile's compile time); 2048^2 matmul peaks in the same run. "
        "speedup_vs_fp32: ratio of the medians; paired_speedup_vs_fp32: median over rounds of "
        "the fp32 (NCHW) step time over the variant's in the same round; "
        "bf16_speedup_as_fit_trains: the same, bf16 against fp32 in the layout fit() uses",
        "quick": args.quick,
        "machine": {
            "cpus": os.cpu_count(),
            "torch_threads": threads,
            "python": platform.python_version(),
            "torch": torch.__version__,
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        },
        "matmul_gflops": peaks,
        "peak_gflops_used": peak,
        "rows": rows,
        "speedup_vs_fp32": speedup,
        "paired_speedup_vs_fp32": paired,
        "bf16_speedup_as_fit_trains": as_fit,
        "load_average": {"start": load_start, "end": load_end, "per_model": loads},
        "cpu_kind": cpu_kind(),
        "default_precision": {m: resolve_precision("auto", m, "cpu") for m in models},
        "note": args.note
        or "2-core machine; load_average (1, 5, 15 min) says how busy it was: a load above "
        "about 1.5 means other jobs shared the cores and wall times are upper bounds",
    }
    write_result(args.out, result)
    print(json.dumps({"peaks": peaks, "bf16_as_fit": as_fit, "load": load_end}, indent=1))


if __name__ == "__main__":
    main()
