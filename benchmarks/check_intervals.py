"""Coverage and width of the calibrated intervals on fresh sessions, and the OOD guard's
flag rates, written to benchmarks/results/intervals.json.

A trained run (``--run``; e.g. ``brakedist train DATA --model specnet --out RUN`` on the
default set) and two or more fresh sets of the same car (``--sets``; e.g. ``brakedist
simulate S2000 --seed 2000 --car-seed 0 --sessions-per-surface 50``). Every window of every
set is predicted once; then for each ordered pair (calibrate on one set, measure on another)
the half-widths are fitted on the first and coverage is measured on the second, per surface,
each session weighted once; with three or more sets, also each set against the others
pooled (twice the calibration sessions). No set is ever both. ``--tyre`` adds a set simulated with
another tyre (``[tire] pitches = 60``) for the OOD guard's flag rate, beside a sine sweep.

Run: ``nice .venv/bin/python benchmarks/check_intervals.py --run RUN --sets A B C
[--tyre T]`` (about 2 min per 100-session set on 2 shared cores).
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np
from _provenance import write_result

from brakedist.data import guards
from brakedist.data.dataset import load_dataset
from brakedist.data.windows import build_windows, gather, labels_for
from brakedist.deploy.runtime import load_predictor
from brakedist.runfolder import load_run, split_for
from brakedist.stats.conformal import LEVELS, coverage, fit_calibration, level_key

OUT = Path(__file__).parent / "results" / "intervals.json"


def _score_set(pred, path: str, L: int, fs: float) -> dict:
    ds = load_dataset(path, progress=False, min_window=L)
    p, y, s, surf, spec = [], [], [], [], []
    for i in range(ds.n_sessions):
        t = build_windows(ds, [i], L)
        x = gather(ds, t)
        p.append(pred.predict(x))
        y.append(labels_for(ds, t).astype(float))
        s.append(np.full(len(t), i))
        surf.append(np.full(len(t), ds.entries[i].surface))
        spec.append(guards.log_spectrum(x, fs))
    return {
        k: np.concatenate(v)
        for k, v in dict(pred=p, label=y, session=s, surface=surf, spec=spec).items()
    }


def _pooled(sets: dict, labels: np.ndarray) -> list[dict]:
    """Leave one set out: calibrate on all the others pooled (more sessions per surface)."""
    pooled = []
    for test_name in sets:
        others = [n for n in sets if n != test_name]
        c = {k: np.concatenate([sets[n][k] for n in others]) for k in ("pred", "label", "surface")}
        # Session ids are per set: offset them so two sets' sessions stay apart.
        c["session"] = np.concatenate(
            [sets[n]["session"] + 1_000_000 * j for j, n in enumerate(others)]
        )
        t = sets[test_name]
        cal = fit_calibration(
            np.abs(c["pred"] - c["label"]),
            c["session"],
            c["surface"],
            (float(labels.min()), float(labels.max())),
        )
        pooled.append(
            {
                "calibrated_on": others,
                "measured_on": test_name,
                "half_width_ft": cal.to_dict()["half_width_ft"],
                "coverage": coverage(t["pred"], t["label"], t["session"], t["surface"], cal),
            }
        )
    return pooled


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--sets", nargs="+", required=True)
    ap.add_argument("--tyre", default=None)
    ap.add_argument("--out", default=str(OUT))
    a = ap.parse_args()
    t0 = time.perf_counter()
    pred = load_predictor(a.run)
    L = pred.contract.window_length
    fs = pred.contract.sample_rate
    spec_run, _ = load_run(a.run)
    ds_tr = load_dataset(spec_run.dataset, progress=False, min_window=L)
    tr_ids = split_for(ds_tr, spec_run).sessions("train")
    tr_spec, tr_sess = [], []
    for i in tr_ids.tolist():
        t = build_windows(ds_tr, [i], L)
        tr_spec.append(guards.log_spectrum(gather(ds_tr, t), fs))
        tr_sess.append(np.full(len(t), i))
    tr_spec, tr_sess = np.concatenate(tr_spec), np.concatenate(tr_sess)
    labels = ds_tr.labels[tr_ids]
    sets = {Path(p).name: _score_set(pred, p, L, fs) for p in a.sets}
    pairs = []
    for cal_name, test_name in itertools.permutations(sets, 2):
        c, t = sets[cal_name], sets[test_name]
        ood = guards.fit_reference(tr_spec, tr_sess, c["spec"], fs, L)
        cal = fit_calibration(
            np.abs(c["pred"] - c["label"]),
            c["session"],
            c["surface"],
            (float(labels.min()), float(labels.max())),
            ood=ood,
        )
        d = guards.ood_distance(t["spec"], np.asarray(ood["reference_db"]))
        pairs.append(
            {
                "calibrated_on": cal_name,
                "measured_on": test_name,
                "half_width_ft": cal.to_dict()["half_width_ft"],
                "coverage": coverage(t["pred"], t["label"], t["session"], t["surface"], cal),
                "coverage_surface_unknown": coverage(
                    t["pred"], t["label"], t["session"], t["surface"], cal, surface_known=False
                ),
                "ood_threshold_db": ood["threshold_db"],
                "ood_flag_rate_fresh": float(np.mean(d > ood["threshold_db"])),
            }
        )
    pooled = _pooled(sets, labels) if len(sets) > 2 else []
    summary = {}
    for s in sorted({k for p in pairs for k in p["coverage"]}):
        summary[s] = {}
        for lv in LEVELS:
            k = level_key(lv)
            cov = [p["coverage"][s][k]["coverage"] for p in pairs if p["coverage"][s][k]]
            wid = [p["coverage"][s][k]["mean_width_ft"] for p in pairs if p["coverage"][s][k]]
            summary[s][k] = {
                "nominal": lv,
                "coverage_mean": float(np.mean(cov)),
                "coverage_min": float(np.min(cov)),
                "coverage_max": float(np.max(cov)),
                "within_5_points_all_pairs": bool(all(abs(v - lv) <= 0.05 for v in cov)),
                "mean_width_ft": float(np.mean(wid)),
            }
            if pooled:
                cov = [p["coverage"][s][k]["coverage"] for p in pooled if p["coverage"][s][k]]
                summary[s][k]["pooled_coverage"] = [round(v, 4) for v in cov]
                summary[s][k]["pooled_within_5_points"] = bool(
                    all(abs(v - lv) <= 0.05 for v in cov)
                )
    ood_cases = {}
    ref = guards.fit_reference(tr_spec, tr_sess, sets[next(iter(sets))]["spec"], fs, L)
    R = np.asarray(ref["reference_db"])
    for name, s in sets.items():
        d = guards.ood_distance(s["spec"], R)
        ood_cases[f"fresh {name}"] = {
            "flag_rate": float(np.mean(d > ref["threshold_db"])),
            "distance_p50_db": float(np.median(d)),
        }
    if a.tyre:
        ty = _score_set(pred, a.tyre, L, fs)
        d = guards.ood_distance(ty["spec"], R)
        ood_cases["tyre (other pitch count)"] = {
            "flag_rate": float(np.mean(d > ref["threshold_db"])),
            "distance_p50_db": float(np.median(d)),
            "mae_ft": float(np.mean(np.abs(ty["pred"] - ty["label"]))),
        }
    tt = np.arange(L) / fs
    sweep = 0.01 * np.sin(2 * np.pi * (100 * tt + 0.5 * (5000 - 100) / tt[-1] * tt**2))
    rng = np.random.default_rng(0)
    xs = (np.tile(sweep, (8, 3, 1)) + 5e-4 * rng.standard_normal((8, 3, L))).astype(np.float32)
    d = guards.ood_distance(guards.log_spectrum(xs, fs), R)
    ood_cases["sine sweep 100-5000 Hz, 0.01 g"] = {
        "flag_rate": float(np.mean(d > ref["threshold_db"])),
        "distance_p50_db": float(np.median(d)),
    }
    res = {
        "run": str(Path(a.run).resolve()),
        "model": pred.contract.model,
        "sets": {
            k: {
                "sessions": int(np.unique(v["session"]).size),
                "windows": int(v["pred"].size),
                "mae_ft": float(np.mean(np.abs(v["pred"] - v["label"]))),
            }
            for k, v in sets.items()
        },
        "method": "split conformal on |error| per window, each session weighted once "
        "(pooled CDF), Mondrian by surface; coverage = mean over sessions of the "
        "share of covered windows",
        "summary_by_surface": summary,
        "pairs": pairs,
        "pooled": pooled,
        "ood": {"threshold_db": ref["threshold_db"], "cases": ood_cases},
        "seconds": time.perf_counter() - t0,
        "note": "wall time on 2 shared cores: an upper bound",
    }
    write_result(a.out, res)
    for s, d in summary.items():
        print(
            s,
            {
                k: f"{v['coverage_mean']:.3f} [{v['coverage_min']:.3f}, "
                f"{v['coverage_max']:.3f}] width {v['mean_width_ft']:.2f}"
                for k, v in d.items()
            },
        )
    print({k: round(v["flag_rate"], 3) for k, v in ood_cases.items()})


if __name__ == "__main__":
    main()
