"""How honest the order tracker's out-of-session fine speed is: leave one session out of a
template learned with it, against templates learned without each fold of sessions.

Step 7 of the tracker (``docs/ordertrack.md``) judges the fallback to the coarse speed on each
training window's fine speed read from outside its session. This script measures, on the
context tracker of ``ordertrack+context`` (1.5 s of context, its settings), the fine speed's
error against truth.csv on the training windows both ways (``oos_folds`` 0: leave one out,
``oos_folds`` 5: folds), and on fresh sessions of the same car read by the fitted tracker:
the honest way is the one whose training figure is near the fresh one.

The sets: the default car (car seed 0), 12 training sessions a surface (the robustness
table's; seed 0) and 25 fresh sessions a surface (seed 1000), resampled to ``--rate``
(1 kHz: where the leave-one-out judgement failed) as ``brakedist import`` does; windows of
0.25 s with at least 0.5 s of context.

Run: ``.venv/bin/python benchmarks/check_oos_folds.py [--rate 1000] [--out JSON]`` (about 2
min on 2 cores). Writes ``benchmarks/results/oos_folds.json``.
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from _provenance import RESULTS, write_result


def _sets(tmp: Path, rate: float):
    from brakedist.data import load_dataset
    from brakedist.data.convert import import_dataset
    from brakedist.sim import ProtocolConfig, SimParams, simulate_dataset

    out = []
    for name, n, seed in (("train", 12, 0), ("fresh", 25, 1000)):
        cfg = ProtocolConfig(sessions_per_surface=n, seed=seed, car_seed=0)
        src = simulate_dataset(tmp / name, cfg, SimParams(), progress=False)
        out.append(load_dataset(import_dataset(src, tmp / f"{name}@{rate:g}", sample_rate=rate)))
    return out


def _rmse_mph(v: np.ndarray, truth: np.ndarray) -> float:
    from brakedist.units import MPH

    return float(np.sqrt(np.mean((v - truth) ** 2)) / MPH)


def _fine_speeds(ds, table, context: int, cfg):
    """The context tracker's step-7 fine speed of each training window with >= 0.5 s of
    context (fit's own internals, as ``fit_state`` calls them), and those windows' truth."""
    from brakedist.data import gather
    from brakedist.experiments.speed import true_speeds
    from brakedist.models.contract import window_meta
    from brakedist.models.ordertrack import fit as F
    from brakedist.models.ordertrack.coarse import fit_coarse
    from brakedist.models.ordertrack.context import held_samples
    from brakedist.models.ordertrack.scale import pin_scale
    from brakedist.units import MPH

    X = gather(ds, table, context)
    meta = window_meta(ds, table)
    keep = held_samples(X) >= int(round((cfg.context_min_s + 0.25) * ds.sample_rate)) - 1
    surfaces = np.asarray(meta.surface).astype(str)[keep]
    names = sorted(set(surfaces.tolist()))
    tr = F._training(
        X[keep], meta.groups[keep], surfaces, names, meta.speed_mph[keep] * MPH,
        ds.sample_rate, cfg,
    )  # fmt: skip
    templates, fixed, own, v_sess = F._templates(tr, cfg)
    offset, v_sess = F._pool_surfaces(tr, cfg, templates, v_sess)
    pinned = pin_scale(tr.v_nominal, v_sess)["log_factor"]
    offset, v_sess = offset + pinned, v_sess * np.exp(pinned)
    sc = F._surface_classifier(tr.feats, surfaces, cfg)[0]
    cvp, sigma, _ = fit_coarse(tr.feats, np.log(v_sess[tr.inv]), tr.inv, cfg, sc.mean_, sc.scale_)
    loo, _ = F._out_of_session_fine(
        tr, replace(cfg, oos_folds=0), templates, fixed, own, offset, cvp, sigma
    )
    folds, _ = F._fold_fine(tr, replace(cfg, oos_folds=5), cvp, sigma)
    return loo, folds, np.exp(cvp), true_speeds(ds, table)[keep]


def main() -> None:
    from brakedist.data import build_windows, gather
    from brakedist.experiments.speed import true_speeds
    from brakedist.models.contract import fit_windows
    from brakedist.models.ordertrack.context import context_config, held_samples
    from brakedist.models.registry import create_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--out", type=Path, default=RESULTS / "oos_folds.json")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="brakedist-folds-") as tmp:
        train, fresh = _sets(Path(tmp), args.rate)
        length = int(round(0.2515 * args.rate))
        ttr = build_windows(train, range(train.n_sessions), length)
        tte = build_windows(fresh, range(fresh.n_sessions), length, hop=length)
        base = create_model("ordertrack+context", length, args.rate)
        loo, folds, coarse, truth = _fine_speeds(
            train, ttr, base.context_samples, context_config(base.config)
        )
        result = {
            "what": "the context tracker's out-of-session fine speed on the training windows, "
            "leave one out against 5 folds, beside fresh sessions read by the fitted tracker",
            "rate_hz": args.rate,
            "sessions_per_surface": {"train": 12, "fresh": 25},
            "train_windows": int(truth.size),
            "train_rmse_mph": {
                "leave_one_out": _rmse_mph(loo, truth),
                "folds": _rmse_mph(folds, truth),
                "coarse": _rmse_mph(coarse, truth),
            },
            "fresh": {},
        }
        for k in (0, 5):
            cfg = replace(base.config, oos_folds=k)
            t0 = time.perf_counter()
            model = fit_windows("ordertrack+context", train, ttr, config=cfg)
            fit_s = time.perf_counter() - t0
            X = gather(fresh, tte, model.context_samples)
            det = model.predict_details(X)
            ctx = det["speed_source"] == "context"
            vt = true_speeds(fresh, tte)
            # The context tracker with its surfaces' fallback switched off (an ood window
            # keeps the coarse speed): the fine speed the judgement was about.
            fine_only = copy.deepcopy(model.context)
            fine_only.state = replace(
                fine_only.state, use_coarse=np.zeros_like(fine_only.state.use_coarse)
            )
            read = fine_only.predict_details(X[ctx])
            result["fresh"][f"oos_folds={k}"] = {
                "fine_rmse_mph": _rmse_mph(read["speed_mps"], vt[ctx]),
                "use_coarse": model.context.state.use_coarse.tolist(),
                "fit_s": fit_s,
                "speed_rmse_mph": _rmse_mph(det["speed_mps"], vt),
                "fallback_fraction": float(np.mean(det["fallback"])),
                "held_s_median": float(np.median(held_samples(X[ctx]))) / args.rate,
            }
        write_result(args.out, result)
        print(result)


if __name__ == "__main__":
    main()
