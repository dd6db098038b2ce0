"""Where the robustness table's 1 kHz row loses: the speeds the context tracker's distance fit
is made on, session by session against truth.csv, beside its fresh reads, on car 0's
12-session robustness sets, and the same sets simulated without the engine's orders.

``ordertrack+context`` fits ``d = a v + b_surface v^2`` on each training session's speed as
its finished templates read it back (``read_fit``). A speed that is off by a per cent there is
2 % of the braking part of the distance, and the fit carries it to every fresh window. This
study records, per set and rate: the fresh windows' ratio to the oracle (per window and after
the vehicle check), each surface's fresh reads against the true speed (bias, RMSE, the share
`ood`, the median error of those kept and of those flagged), and each training session's
distance-fit speed against its true speed (in per cent). ``--no-engine`` adds the same sets
simulated with ``[powertrain] order2_g = 0`` (the engine's 2nd, 4th and 1st orders gone: a
diagnosis of the mechanism, not a car anyone drives); nothing is chosen on either.

Run: ``.venv/bin/python benchmarks/studies/check_fit_speeds.py [--rates 1000 25000]
[--no-engine] [--data DIR]`` (about 1 min a rate, sets cached; 2 min more to simulate the
sets without the engine). Writes benchmarks/studies/results/fit_speeds_robust.json.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _provenance
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import write_result  # noqa: E402
from check_context_floor import _scores  # noqa: E402
from check_context_read import scoring_set_of  # noqa: E402
from check_low_rate_surfaces import sets  # noqa: E402

MPH = 0.44704
NO_ENGINE = "[powertrain]\norder2_g = 0.0\n"


def _fit_speeds(c: dict):
    """``ordertrack+context`` fitted on ``c``'s training windows, and the session speeds its
    context tracker's distance fit was made on (``(speeds, surface index)``, sessions in
    order), caught as the fit hands them to ``distance_fit_shared``."""
    import brakedist.models.ordertrack.fit as fit_module
    from brakedist.models.contract import fit_windows

    caught, real = [], fit_module.distance_fit_shared

    def catch(v, y, group, n_groups):
        caught.append((np.array(v, float), np.array(group)))
        return real(v, y, group, n_groups)

    fit_module.distance_fit_shared = catch
    try:
        model = fit_windows("ordertrack+context", c["train"], c["ttr"])
    finally:
        fit_module.distance_fit_shared = real
    return model, caught[-1]  # the window tracker's fit comes first, the context's last


def one(c: dict, label: dict) -> dict:
    """One set: the fresh reads by surface, the distance fit's speeds by session."""
    from brakedist.data import gather
    from brakedist.experiments.speed import true_speeds
    from brakedist.models.contract import window_meta
    from brakedist.models.ordertrack.context import held_samples

    model, (v_fit, group) = _fit_speeds(c)
    out = {**label, "fresh": _scores(model, c, "by context held"), "surfaces": {}}
    x = gather(c["fresh"], c["tte"], model.context_samples)
    det = model.predict_details(x)
    fresh_surface = np.asarray(c["fresh"].surfaces[c["tte"].session]).astype(str)
    X = gather(c["train"], c["ttr"], model.context_samples)
    rows = held_samples(X) >= model.window_length + model.config.context_min_s * model.sample_rate
    sessions = np.asarray(window_meta(c["train"], c["ttr"]).groups)[rows]
    vt = true_speeds(c["train"], c["ttr"])[rows]
    true_s = np.array([np.median(vt[sessions == i]) for i in np.unique(sessions)])
    for j, name in enumerate(model.context.surfaces):
        m = fresh_surface == name
        err = (det["speed_mps"][m] - c["vt"][m]) / MPH
        ood = det["ood"][m]
        kept = float(np.median(np.abs(err[~ood]))) if (~ood).any() else None
        off = 100 * (v_fit[group == j] / true_s[group == j] - 1)
        out["surfaces"][name] = {
            "fresh_bias_mph": float(err.mean()),
            "fresh_rmse_mph": float(np.sqrt(np.mean(err**2))),
            "fresh_ood_fraction": float(ood.mean()),
            "fresh_kept_median_abs_mph": kept,
            "falls_back": bool(model.context.state.use_coarse[j]),
            "fit_speed_error_pct": [round(float(e), 2) for e in off],
            "fit_speed_error_mean_pct": float(off.mean()),
            "fit_speed_error_sd_pct": float(off.std()),
        }
    print(label, round(out["fresh"]["after_vehicle_check"], 4),
          {k: round(v["fit_speed_error_sd_pct"], 2) for k, v in out["surfaces"].items()},
          flush=True)  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[1000.0, 25000.0])
    ap.add_argument("--no-engine", action="store_true", help="also the sets without the engine")
    ap.add_argument("--data", type=Path, default=None, help="cache the simulated sets here")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    out = a.out or Path(__file__).resolve().parent / "results" / "fit_speeds_robust.json"
    result = {
        "what": "ordertrack+context on car 0's robustness sets (12 + 12 sessions a surface): "
        "the fresh reads by surface and the speeds its distance fit was made on, by session, "
        "against truth.csv; with --no-engine the same sets without the engine's orders",
        "tuned_on": "nothing chosen: a diagnosis",
        "runs": [],
    }
    with tempfile.TemporaryDirectory(prefix="brakedist-fit-speeds-") as tmp:
        root = a.data or Path(tmp)
        physics = [("default", root, "")]
        if a.no_engine:
            physics.append(("no engine orders", root / "no_engine", NO_ENGINE))
        for name, at, toml in physics:
            for rate in a.rates:
                c = scoring_set_of(*sets(rate, at, toml), rate)
                result["runs"].append(one(c, {"physics": name, "rate_hz": rate}))
                write_result(out, result)


if __name__ == "__main__":
    main()
