"""What ``make demo`` would take on an AVX2-only CPU: an estimate, until one is lent.

No AVX2-only machine has run the current default profile. This scales each stage of the
latest stored run on AVX512-BF16 (``reproduce_default_avx512_bf16.json``) by the ratio of
the same stage's time on the AVX2-only CPU (``reproduce_default_avx2.json``, at 46561ba) to
its time on AVX512-BF16 at the nearest stored commit (``..._bf16_bright.json``, 06602ed):
``resnet2d``'s bf16 rows, for example, train about 2.8 times slower there in fp32. The time
no stage records (the references, MiniRocket and the trackers' rows, the report) is scaled
by the median ratio. The two older runs are 116 commits and two days apart, on machines
that vary by ~1.4x from day to day: a reader should take the result to within that.

Run: ``.venv/bin/python benchmarks/estimate_avx2.py``; writes
results/reproduce_default_avx2_estimate.json.
"""

from __future__ import annotations

import json
import statistics

from _provenance import RESULTS, write_result

NOW = "reproduce_default_avx512_bf16.json"
AVX2 = "reproduce_default_avx2.json"
REF = "reproduce_default_avx512_bf16_bright.json"
NOT_STAGES = ("train_s", "reused_runs", "total_s")


def estimate(now: dict, avx2: dict, ref: dict) -> dict:
    """Per-stage ratios and the scaled total (seconds) from three runs' ``timings_s``."""
    ratios = {
        k: avx2[k] / ref[k] for k in now if k not in NOT_STAGES and ref.get(k, 0) > 0 and k in avx2
    }
    median = statistics.median(ratios.values())
    stages = {k: v * ratios.get(k, median) for k, v in now.items() if k not in NOT_STAGES}
    rest = now["total_s"] - sum(v for k, v in now.items() if k not in NOT_STAGES)
    total = sum(stages.values()) + rest * median
    return {
        "ratios": {k: round(r, 3) for k, r in ratios.items()},
        "median_ratio": round(median, 3),
        "stages_s": {k: round(v, 1) for k, v in stages.items()},
        "unstaged_s": round(rest, 1),
        "total_s": round(total, 1),
        "total_min": round(total / 60, 1),
    }


def main() -> None:
    runs = {f: json.loads((RESULTS / f).read_text()) for f in (NOW, AVX2, REF)}
    got = estimate(*(runs[f]["timings_s"] for f in (NOW, AVX2, REF)))
    record = {
        "what": __doc__.split("\n\n")[0],
        "estimate": True,
        "from": {f: runs[f]["provenance"]["commit"] for f in runs},
        "measured_min_avx512_bf16": runs[NOW]["total_min"],
        **got,
        "goal_s": 1500.0,
        "goal_met": got["total_s"] <= 1500.0,
    }
    out = RESULTS / "reproduce_default_avx2_estimate.json"
    write_result(out, record)
    print(f"estimated {got['total_min']} min on AVX2-only; wrote {out}")


if __name__ == "__main__":
    main()
