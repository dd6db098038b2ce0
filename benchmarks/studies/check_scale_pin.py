"""How well the nominal column pins the order tracker's speed scale, over many drawn data sets.

The tracker reads every session's speed up to one common factor, pinned by data_entry.csv's
``speed_mph`` column (``brakedist.models.ordertrack.scale``). This script draws the default
protocol's sessions for car seeds 0..N-1 exactly as ``simulate`` does (the session plan and
each session's exact speed: nominal + its conditions stream's uniform draw, +-2 mph) without
simulating any signal, hands the pin the exact speeds (optionally with a per-session
reading noise, as the tracker's speeds carry: 0.18-0.19 % on tuning cars 0 and 3, 1.1 % on
car 61), and records the pin's error against the known factor, for the estimate shipped
(``pin_scale``: the errors' shape fitted) and the one before it (1e509fe; their 20 %-trimmed
mean), with the stated standard error beside the errors' spread. No tracker is fitted: this
is the pin alone, the floor a tracker whose speeds are exact up to the factor would reach.

Run: ``.venv/bin/python benchmarks/studies/check_scale_pin.py [--seeds 200] [--noise 0 0.002 0.01]
[--sessions-per-surface 25] [--out JSON]`` (about 1 min on 2 cores). Writes
benchmarks/studies/results/scale_pin_200_cars.json.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _provenance
from _provenance import write_result  # noqa: E402


def draws(n_seeds: int, per_surface: int):
    """(nominal, exact) speeds in m/s of the default protocol's sessions, per car seed."""
    from brakedist.sim.plan import ProtocolConfig, plan_sessions
    from brakedist.sim.protocol import draw_set_speed_mps, session_seeds
    from brakedist.units import MPH

    for seed in range(n_seeds):
        cfg = ProtocolConfig(seed=seed, car_seed=seed, sessions_per_surface=per_surface)
        plans = plan_sessions(cfg)
        rcs = [np.random.default_rng(session_seeds(cfg, p.index)[0]) for p in plans]
        vt = [draw_set_speed_mps(p, cfg, rc) for p, rc in zip(plans, rcs, strict=True)]
        yield np.array([p.speed_mph for p in plans]) * MPH, np.array(vt)


def main() -> None:
    from brakedist.models.ordertrack.scale import pin_scale

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=200, help="car seeds 0..N-1 drawn")
    ap.add_argument(
        "--noise",
        type=float,
        nargs="+",
        default=[0.0, 0.002, 0.01],
        help="relative per-session noise on the speeds handed to the pin",
    )
    ap.add_argument("--sessions-per-surface", type=int, default=25)
    ap.add_argument("--boot-seeds", type=int, default=40, help="seeds whose stated SE is computed")
    ap.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "scale_pin_200_cars.json"
    )
    args = ap.parse_args()
    factor = 1.03  # the tracker's speeds read 3 % slow before the pin
    rows = []
    for noise in args.noise:
        rng = np.random.default_rng(0)
        new, old, se, betas = [], [], [], []
        for i, (vn, vt) in enumerate(draws(args.seeds, args.sessions_per_surface)):
            est = vt * np.exp(rng.normal(0, noise, vt.size)) / factor
            fit = pin_scale(vn, est, n_boot=100 if i < args.boot_seeds else 0)
            new.append(fit["log_factor"] - np.log(factor))
            old.append(fit["trimmed_log_factor"] - np.log(factor))
            betas.append(fit["beta"])
            if i < args.boot_seeds:
                se.append(fit["se"])
        new, old = 100 * np.array(new), 100 * np.array(old)
        row = {
            "noise_pct": 100 * noise,
            "seeds": args.seeds,
            "error_rms_pct": {
                "pin_scale": float(np.sqrt(np.mean(new**2))),
                "trimmed_mean": float(np.sqrt(np.mean(old**2))),
            },
            "error_p95_abs_pct": {
                "pin_scale": float(np.quantile(np.abs(new), 0.95)),
                "trimmed_mean": float(np.quantile(np.abs(old), 0.95)),
            },
            "stated_se_mean_pct": float(100 * np.mean(se)),
            "share_beta_at_least_16": float(np.mean(np.array(betas) >= 16)),
        }
        rows.append(row)
        print(row, flush=True)
    write_result(
        args.out,
        {
            "what": __doc__.split("\n")[0],
            "sessions_per_surface": args.sessions_per_surface,
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
