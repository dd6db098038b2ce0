"""How much of a robustness row is its draw: chosen rows of the table
(``experiments.robust.robustness``, as ``make demo`` runs it) on other seeds than the table's.

The table trains each row on one 12 + 12-session draw of car 0 (training seed 0, test seed
500, car seed 0). This study runs the same rows, with the same function and settings, on
other seeds (training seed N, test seed N + 500, car seed N: another car of the family and
other sessions) and records each row's ratio to the oracle for both trackers, so a reader can
see how far one draw moves a row. Nothing is chosen on it.

Run: ``.venv/bin/python benchmarks/studies/check_robust_seeds.py [--seeds 1 2 3 4]
[--rows NAME ...]`` (about 3 min a seed for the default rows on 2 quiet cores). Writes
benchmarks/studies/results/robust_seeds.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _provenance
from _provenance import RESULTS, write_result  # noqa: E402

ROWS = ("baseline", "sample rate 1 kHz", "sample rate 500 Hz", "real-cabin profile")


def _ratios(row: dict) -> dict:
    """Both trackers' ratio to the oracle of one row (None where not fitted)."""
    context = row.get("context") or {}
    return {
        "ordertrack": row.get("ratio_to_oracle"),
        "ordertrack+context": context.get("ratio_to_oracle"),
        "ordertrack+context_fallback_fraction": context.get("fallback_fraction"),
    }


def main() -> None:
    from brakedist.experiments.profiles import get_profile
    from brakedist.experiments.robust import ROBUSTNESS, robustness

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--rows", nargs="+", default=list(ROWS))
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    out = a.out or Path(__file__).resolve().parent / "results" / "robust_seeds.json"
    prof = get_profile("default")
    rows = tuple(r for r in ROBUSTNESS if r.name in a.rows)
    table = {r["name"]: r for r in _stored_table()}
    result = {
        "what": "chosen robustness rows on other seeds (training N, test N + 500, car N), "
        "the default profile's sessions and settings; seed 0 is the stored table's",
        "tuned_on": "nothing chosen: a measurement of the rows' spread over draws",
        "sessions_per_surface": list(prof.robust_sessions),
        "rows": {r.name: {"0": _ratios(table[r.name])} for r in rows if r.name in table},
    }
    for seed in a.seeds:
        got = robustness(rows, prof.sim, *prof.robust_sessions, seed=seed, progress=True)
        for rec in got:
            result["rows"].setdefault(rec["name"], {})[str(seed)] = _ratios(rec)
        result["summary"] = _summary(result["rows"])
        write_result(out, result)


def _stored_table() -> list[dict]:
    return json.loads((RESULTS / "robust_rows.json").read_text())["rows"]


def _summary(rows: dict) -> dict:
    """Per row and tracker: the mean, least and most ratio over the seeds run."""
    out = {}
    for name, by_seed in rows.items():
        out[name] = {}
        for tracker in ("ordertrack", "ordertrack+context"):
            v = [r[tracker] for r in by_seed.values() if r[tracker] is not None]
            if v:
                out[name][tracker] = {
                    "mean": float(np.mean(v)),
                    "min": float(np.min(v)),
                    "max": float(np.max(v)),
                    "seeds": len(v),
                }
    return out


if __name__ == "__main__":
    main()
