"""The window tracker's band at low sample rates: the evidence for ``band_span_min``.

At 1 kHz 0.45 fs cuts ``band_hz`` (150-3000 Hz) to 150-450 Hz, orders 33-100 of the wheel at
20 mph, and the quarter-second tracker fell back to its coarse speed on every window; at 500
Hz nothing was left and it could not be fitted. ``band_span_min`` (7.5) brings the band's
bottom down to keep that ratio, not under the context band's 60 Hz. This script fits each
tracker with it and without it (``band_span_min`` 0) on cars no setting was chosen on (the
family's report cars, 101-105) and scores both on the same fresh windows. ``ordertrack+context``
sets it (``context.CONTEXT_BAND_SPAN_MIN``); ``ordertrack`` does not (docs/ordertrack.md: on
the robustness table's 12 sessions a surface it read worse with it).

The 60 Hz floor is the context band's bottom, chosen on car 0 (docs/ordertrack.md); the
lead (the quarter-second tracker's band from 60 Hz at 1 kHz) was seen on cars 0 and 1.

Per car: the default protocol's 50 sessions (seed N, car N) to fit on, 100 fresh sessions
(seed N + 1000) to score on, windows that do not overlap, resampled with ``brakedist
import`` (``check_context_read.scoring_set``). Scores: MAE over the oracle's (truth.csv's
expected distance), the speed RMSE against truth.csv, the share of windows on the coarse
speed, and for ``ordertrack+context`` the windows read without context alone.

Usage: python benchmarks/check_low_rate_band.py [--cars 101 102 103 104 105]
           [--rates 1000] [--data DIR] [--out FILE]
(about 4 min a car to simulate, 1 min to fit the four trackers at 1 kHz, on 2 cores.)
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from _provenance import RESULTS, write_result
from check_context_read import MPH, scoring_set

MODELS = ("ordertrack", "ordertrack+context")


def _score(model, fresh, tte, y, refs, vt) -> dict:
    from brakedist.data import gather

    d = model.predict_details(gather(fresh, tte, model.context_samples))
    err, orc = np.abs(d["distance_ft"] - y), np.abs(refs["oracle"] - y)
    out = {
        "band_hz": list(model.config.band_hz),
        "ratio_to_oracle": float(err.mean() / orc.mean()),
        "speed_rmse_mph": float(np.sqrt(np.mean((d["speed_mps"] - vt) ** 2)) / MPH),
        "fallback_fraction": float(np.mean(d["fallback"])),
    }
    src = d.get("speed_source")
    if src is not None:
        nc = src != "context"
        out["no_context_ratio_to_oracle"] = float(err[nc].mean() / orc[nc].mean())
    return out


def one(car: int, rate: float, root: Path) -> dict:
    """Both trackers with and without ``band_span_min`` on one car at one rate."""
    from brakedist.errors import InputError
    from brakedist.models.contract import fit_windows
    from brakedist.models.ordertrack.context import CONTEXT_BAND_SPAN_MIN
    from brakedist.models.registry import create_model

    c = scoring_set(car, rate, root)
    train, fresh, ttr, tte = c["train"], c["fresh"], c["ttr"], c["tte"]
    y, refs, vt = c["y"], c["refs"], c["vt"]
    out: dict = {"car_seed": car, "rate_hz": rate}
    for name in MODELS:
        base = create_model(name, c["length"], rate).config  # the registered model's settings
        on = replace(base, band_span_min=CONTEXT_BAND_SPAN_MIN)
        for key, cfg in (("band_span_min", on), ("off", replace(base, band_span_min=0.0))):
            try:
                model = fit_windows(name, train, ttr, config=cfg)
            except InputError as err:
                out[f"{name}/{key}"] = {"not_fitted": err.message}
                continue
            out[f"{name}/{key}"] = _score(model, fresh, tte, y, refs, vt)
            print(car, rate, name, key, out[f"{name}/{key}"], flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cars", type=int, nargs="+", default=[101, 102, 103, 104, 105])
    ap.add_argument("--rates", type=float, nargs="+", default=[1000.0])
    ap.add_argument("--data", type=Path, default=None, help="cache the simulated sets here")
    ap.add_argument("--out", type=Path, default=RESULTS / "low_rate_band.json")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = a.data or Path(tmp)
        runs = [one(c, r, root) for c in a.cars for r in a.rates]
    mean = {
        f"{m}/{k}": float(np.mean([r[f"{m}/{k}"]["ratio_to_oracle"] for r in runs]))
        for m in MODELS
        for k in ("band_span_min", "off")
        if all("ratio_to_oracle" in r[f"{m}/{k}"] for r in runs)
    }
    out = {
        "what": "the window tracker's band at low rates, with band_span_min and without",
        "chosen_on": "the 60 Hz floor: car 0 (the context band); the lead: cars 0 and 1",
        "mean_ratio_to_oracle": mean,
        "runs": runs,
    }
    print("wrote", write_result(a.out, out))


if __name__ == "__main__":
    main()
